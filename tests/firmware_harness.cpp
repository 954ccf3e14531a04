// Host harness for tests/test_firmware.py: runs rock_core.h (the firmware's own header) on lines from stdin.
//   F la cx cy qw qx qy qz gu gv gw angle velocity  -> the 15 observation values and theta
//   T n, then n F-lines (without the F)              -> the 45-value observation after n steps
//   Q scale zero_point x                             -> the int8 quantisation of x
//   R / A f0..f14                                    -> reset / step the projection controller on a frame
//   V action motor_velocity                          -> the velocity loop's voltage
//   P hex                                            -> 1 mode cx cy centred seq if accepted, else 0
//   C hex                                            -> parsed, then the obeyed command: cx cy centred
//   S x y                                            -> the station's stick from its two axes
//   J held motor_angle motor_velocity now_ms         -> jump phase, volts, coast
//   K driving action f0..f14 / k                    -> recovery: action fired gave_up / reset
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#include "rock_core.h"

static bool read_state(RockState* s) {
  return scanf("%f %f %f %f %f %f %f %f %f %f %f %f", &s->last_action, &s->command[0], &s->command[1],
               &s->quat[0], &s->quat[1], &s->quat[2], &s->quat[3], &s->gyro_body[0], &s->gyro_body[1],
               &s->gyro_body[2], &s->motor_angle, &s->motor_velocity) == 12;
}

int main() {
  char op[4];
  RockProjection projection = {0.0f, false};
  RockJump jump = {ROCK_JUMP_IDLE, 0};
  RockRecovery recovery;
  rock_recovery_reset(&recovery);
  RockCommand obeyed = {ROCK_MODE_STOP, {1.0f, 0.0f}, false, 0, 0, ROCK_PACKET_VERSION};
  while (scanf("%3s", op) == 1) {
    if (op[0] == 'F') {
      RockState s;
      if (!read_state(&s)) return 2;
      float frame[ROCK_OBS_FRAME];
      rock_observation_frame(&s, frame);
      for (int k = 0; k < ROCK_OBS_FRAME; ++k) printf("%.9g ", frame[k]);
      printf("%.9g\n", rock_projection_angle(s.quat, s.command));
    } else if (op[0] == 'T') {
      int n;
      if (scanf("%d", &n) != 1) return 2;
      float obs[ROCK_OBS_SIZE];
      for (int i = 0; i < n; ++i) {
        RockState s;
        if (!read_state(&s)) return 2;
        float frame[ROCK_OBS_FRAME];
        rock_observation_frame(&s, frame);
        if (i == 0) rock_fill_history(obs, frame); else rock_push_frame(obs, frame);
      }
      for (int k = 0; k < ROCK_OBS_SIZE; ++k) printf("%.9g%c", obs[k], k + 1 < ROCK_OBS_SIZE ? ' ' : '\n');
    } else if (op[0] == 'Q') {
      float scale, x;
      int zero_point;
      if (scanf("%f %d %f", &scale, &zero_point, &x) != 3) return 2;
      printf("%d\n", rock_quantize(x, scale, zero_point));
    } else if (op[0] == 'R') {
      projection.has_previous = false;
    } else if (op[0] == 'A') {
      float frame[ROCK_OBS_FRAME];
      for (int k = 0; k < ROCK_OBS_FRAME; ++k) if (scanf("%f", &frame[k]) != 1) return 2;
      printf("%.9g\n", rock_projection_action(&projection, frame, ROCK_CONTROL_PERIOD_US * 1e-6f));
    } else if (op[0] == 'k') {
      rock_recovery_reset(&recovery);
    } else if (op[0] == 'K') {
      int driving;
      float action, frame[ROCK_OBS_FRAME];
      if (scanf("%d %f", &driving, &action) != 2) return 2;
      for (int k = 0; k < ROCK_OBS_FRAME; ++k) if (scanf("%f", &frame[k]) != 1) return 2;
      const float out = rock_recovery_action(&recovery, frame, action, driving != 0);
      printf("%.9g %u %d\n", out, recovery.fired, recovery.gave_up ? 1 : 0);
    } else if (op[0] == 'V') {
      float action, velocity;
      if (scanf("%f %f", &action, &velocity) != 2) return 2;
      printf("%.9g\n", rock_velocity_loop_volts(action, velocity));
    } else if (op[0] == 'J') {
      int held;
      float angle, velocity;
      unsigned now_ms;
      if (scanf("%d %f %f %u", &held, &angle, &velocity, &now_ms) != 4) return 2;
      bool coast;
      const float volts = rock_jump_volts(&jump, held != 0, angle, velocity, now_ms, &coast);
      printf("%u %.9g %d\n", jump.phase, volts, coast ? 1 : 0);
    } else if (op[0] == 'P' || op[0] == 'C') {
      char hex[1024];
      if (scanf("%1023s", hex) != 1) return 2;
      uint8_t bytes[512];
      int length = 0;
      if (strcmp(hex, "-") != 0)
        for (int i = 0; hex[i] && hex[i + 1]; i += 2) bytes[length++] = (uint8_t)strtol(std::string(hex + i, 2).c_str(), 0, 16);
      RockCommand command = {255, {0, 0}, false, 0, 0, 0};
      const bool parsed = rock_parse_command(bytes, length, &command);
      if (op[0] == 'C') {
        if (parsed) rock_command_obey(&obeyed, &command);
        printf("%d %.9g %.9g %d\n", parsed ? 1 : 0, obeyed.command[0], obeyed.command[1],
               obeyed.centred ? 1 : 0);
      } else if (parsed) {
        printf("1 %u %.9g %.9g %d %u\n", command.mode, command.command[0], command.command[1],
               command.centred ? 1 : 0, command.sequence);
      } else {
        printf("0 %u\n", command.mode);
      }
    } else if (op[0] == 'S') {
      float x, y, stick[2];
      if (scanf("%f %f", &x, &y) != 2) return 2;
      rock_station_stick(x, y, stick);
      printf("%.9g %.9g\n", stick[0], stick[1]);
    }
    fflush(stdout);
  }
  return 0;
}
