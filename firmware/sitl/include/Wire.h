// Host stand-in for arduino-esp32's Wire.h: begin, the timeout, and an address probe (a write of
// no bytes: 0 when the device ACKs, 2 on a NACK of its address).
#pragma once
#include <Arduino.h>
class TwoWire {
 public:
  bool begin(int, int, uint32_t) { return !world_fails("Wire.begin"); }  // false: no driver
  void setTimeOut(uint16_t) {}
  void beginTransmission(uint8_t) {}
  uint8_t endTransmission(bool = true) { return world_i2c_probe() ? 0 : 2; }
};
static TwoWire Wire;
