// Host stand-in for the Arduino core (arduino-esp32 3.x): only what rock.ino and the other
// stand-ins call. Time is the world's virtual time; each call costs its entry of the budget.
#pragma once
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <string>

#include "../world.h"

inline uint32_t micros() { world_cost(SITL_COST_call); return world_micros(); }
inline uint32_t millis() { world_cost(SITL_COST_call); return world_micros() / 1000; }
inline void delay(uint32_t ms) { world_spend_us(ms * 1000); }

// The XIAO ESP32S3's pin names (variants/XIAO_ESP32S3/pins_arduino.h).
static const uint8_t D4 = 5, D5 = 6, D6 = 43, D7 = 44;
#define SERIAL_8N1 0x800001c

class String {
 public:
  String(const char* text = "") : text_(text) {}
  const char* c_str() const { return text_.c_str(); }
 private:
  std::string text_;
};

// Serial (USB CDC) is text for the host; Serial1 is the motor module's UART.
class HardwareSerial {
 public:
  explicit HardwareSerial(bool to_module) : to_module_(to_module) {}
  void begin(unsigned long, uint32_t = SERIAL_8N1, int8_t = -1, int8_t = -1) {}
  size_t write(const uint8_t* bytes, size_t length) {
    if (to_module_) world_uart_write(bytes, length);
    return length;
  }
  int available() { return to_module_ ? world_uart_available() : 0; }
  size_t readBytes(uint8_t* bytes, size_t length) {
    return to_module_ ? (size_t)world_uart_read(bytes, (int)length) : 0;
  }
  size_t printf(const char* format, ...) __attribute__((format(printf, 2, 3))) {
    char text[512];
    va_list args;
    va_start(args, format);
    const int n = vsnprintf(text, sizeof(text), format, args);
    va_end(args);
    if (!to_module_) world_serial(text);
    return n < 0 ? 0 : (size_t)n;
  }
  size_t println(const char* text) { return printf("%s\n", text); }
 private:
  bool to_module_;
};
inline HardwareSerial Serial(false), Serial1(true);
#define F(text) (text)

// FreeRTOS critical sections: the radio callback (world.cpp) waits while one is held.
typedef int portMUX_TYPE;
#define portMUX_INITIALIZER_UNLOCKED 0
#define portENTER_CRITICAL(mux) ((void)(mux), world_critical(1))
#define portEXIT_CRITICAL(mux) ((void)(mux), world_critical(0))
typedef void* TaskHandle_t;
#include <esp_system.h>
