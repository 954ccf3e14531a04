// sketch.cpp: rock.ino itself, as committed, compiled on the host against the stand-ins in
// include/ (firmware.sitl builds it; a fresh copy is loaded at every boot, so a restart starts from
// fresh file-scope state).
#include "../rock/rock.ino"

extern "C" void sitl_setup() { setup(); }
extern "C" void sitl_loop() { loop(); }
