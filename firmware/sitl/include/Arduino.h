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
inline uint32_t millis() { world_cost(SITL_COST_call); return world_millis(); }
inline void delay(uint32_t ms) { world_spend_us(ms * 1000); }

// The XIAO ESP32S3's pin names (variants/XIAO_ESP32S3/pins_arduino.h); the I2C pins' levels are
// the world's (a stuck SDA reads low; SCL pulses free it).
static const uint8_t D4 = 5, D5 = 6, D6 = 43, D7 = 44;
#define LOW 0
#define HIGH 1
#define INPUT_PULLUP 0x05
#define OUTPUT_OPEN_DRAIN 0x13
inline void pinMode(uint8_t, uint8_t) { world_cost(SITL_COST_call); }
inline void digitalWrite(uint8_t pin, uint8_t level) { world_cost(SITL_COST_call);
                                                       world_gpio_write(pin, level); }
inline int digitalRead(uint8_t pin) { world_cost(SITL_COST_call); return world_gpio_read(pin); }
inline void delayMicroseconds(uint32_t us) { world_spend_us(us); }
#define SERIAL_8N1 0x800001c

class String {
 public:
  String(const char* text = "") : text_(text) {}
  const char* c_str() const { return text_.c_str(); }
 private:
  std::string text_;
};

// Serial (USB CDC) is text for the host; Serial1 is the motor module's UART, whose receiver
// (world.cpp, uart_receive) holds bytes back as the ESP32's driver does. As in arduino-esp32 3.x
// (cores/esp32/HardwareSerial.cpp): setRxFIFOFull and setRxTimeout fail before begin() (no uart
// yet) but keep their values for it, and setRxFIFOFull takes 1..126 (SOC_UART_FIFO_LEN - 2);
// readBytes waits up to the Stream timeout (1000 ms) for all it asked, read never waits.
class HardwareSerial {
 public:
  explicit HardwareSerial(bool to_module) : to_module_(to_module) {}
  void begin(unsigned long baud, uint32_t = SERIAL_8N1, int8_t = -1, int8_t = -1) {
    if (to_module_) world_uart_begin((uint32_t)baud, rx_full_, rx_timeout_);
    begun_ = true;
  }
  bool setRxFIFOFull(uint8_t bytes) {
    if (bytes == 0 || bytes >= 127) return false;
    rx_full_ = bytes;
    return begun_ && (!to_module_ || world_uart_configure(rx_full_, rx_timeout_));
  }
  bool setRxTimeout(uint8_t symbols) {
    rx_timeout_ = symbols;
    return begun_ && (!to_module_ || world_uart_configure(rx_full_, rx_timeout_));
  }
  size_t write(const uint8_t* bytes, size_t length) {
    if (to_module_) world_uart_write(bytes, length);
    return length;
  }
  int available() { return to_module_ ? world_uart_available() : 0; }
  void setTxTimeoutMs(uint32_t ms) {           // HWCDC's: how long a write may wait for the host
    if (!to_module_ && !world_serial_timeout_ignored()) tx_timeout_ms_ = ms;
  }
  size_t read(uint8_t* bytes, size_t length) {
    return to_module_ ? (size_t)world_uart_read(bytes, (int)length) : 0;
  }
  size_t readBytes(uint8_t* bytes, size_t length) {
    size_t n = read(bytes, length);
    for (uint32_t waited_us = 0; to_module_ && n < length && waited_us < 1000000;
         waited_us += 100) {
      world_spend_us(100);
      n += read(bytes + n, length - n);
    }
    return n;
  }
  size_t printf(const char* format, ...) __attribute__((format(printf, 2, 3))) {
    char text[512];
    va_list args;
    va_start(args, format);
    const int n = vsnprintf(text, sizeof(text), format, args);
    va_end(args);
    if (!to_module_) world_serial(text, tx_timeout_ms_);
    return n < 0 ? 0 : (size_t)n;
  }
  size_t println(const char* text) { return printf("%s\n", text); }

 private:
  bool to_module_, begun_ = false;
  uint8_t rx_full_ = 0, rx_timeout_ = 2;       // 0: begin() chooses (120 above 57600 baud)
  uint32_t tx_timeout_ms_ = 100;               // HWCDC's tx_timeout_ms
};
// static, not inline: GCC makes an inline variable one object in the whole process
// (STB_GNU_UNIQUE), which every later boot's fresh copy of the sketch would share.
static HardwareSerial Serial(false), Serial1(true);
#define F(text) (text)

// FreeRTOS critical sections: the radio callback (world.cpp) waits while one is held.
typedef int portMUX_TYPE;
#define portMUX_INITIALIZER_UNLOCKED 0
#define portENTER_CRITICAL(mux) ((void)(mux), world_critical(1))
#define portEXIT_CRITICAL(mux) ((void)(mux), world_critical(0))
typedef void* TaskHandle_t;
#include <esp_system.h>
