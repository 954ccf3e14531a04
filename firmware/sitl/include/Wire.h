// Host stand-in for arduino-esp32's Wire.h: begin, the timeout, and an address probe (a write of
// no bytes: 0 when the device ACKs, 2 on a NACK of its address).
#pragma once
#include <Arduino.h>
// As arduino-esp32 3.x's Wire.cpp: endTransmission maps the driver's result to 0 (ESP_OK), 2
// (ESP_FAIL: a NACK), 5 (ESP_ERR_TIMEOUT: here a slave holding SDA low, each try costing the
// timeout, 50 ms unless setTimeOut), 4 otherwise; end() releases the pins.
class TwoWire {
 public:
  bool begin(int, int, uint32_t) {
    if (world_fails("Wire.begin")) return false;                   // no driver
    world_wire_released(0);
    return true;
  }
  bool end() { world_wire_released(1); return true; }
  void setTimeOut(uint16_t ms) { timeout_ms_ = ms; }
  uint16_t getTimeOut() { return timeout_ms_; }
  void beginTransmission(uint8_t) {}
  uint8_t endTransmission(bool = true) { return (uint8_t)world_i2c_transfer(timeout_ms_); }
 private:
  uint16_t timeout_ms_ = 50;
};
static TwoWire Wire;
