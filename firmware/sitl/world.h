// world.h: what the host stand-ins (include/) ask of the simulated world (world.cpp): virtual
// time, the motor module's UART, the BNO085, ESP-NOW, the task watchdog and inference. Plain C
// calls, so that the sketch (loaded afresh at every boot) and the world (loaded once) link.
#pragma once
#include <stddef.h>
#include <stdint.h>

// The costs of the calls the sketch makes, microseconds: firmware.FIRMWARE_BUDGET_US, sent by the
// host (firmware.sitl) in this order (sitl_cost_names lists them).
#define SITL_COSTS(X) X(call) X(imu_report) X(imu_poll) X(imu_begin) X(i2c_probe) \
  X(uart_byte) X(motor_latency) X(decide) X(inference_ram) X(inference_flash) X(radio_send) \
  X(boot) X(serial_write)
enum SitlCost {
#define SITL_ENUM(name) SITL_COST_##name,
  SITL_COSTS(SITL_ENUM)
  SITL_COST_COUNT
};

// The motor module's packet: 0x55, length, type, payload (length bytes), CRC-16 (CCITT, over
// length, type and payload), as the Vertiq packets are laid out (7 bytes for a request).
static inline uint16_t sitl_crc16(const uint8_t* data, int length) {
  uint16_t crc = 0xFFFF;
  for (int i = 0; i < length; ++i) {
    crc ^= (uint16_t)data[i] << 8;
    for (int bit = 0; bit < 8; ++bit)
      crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
  }
  return crc;
}

extern "C" {
uint32_t world_micros();                       // since this boot, wrapping at 2^32 us
uint32_t world_millis();                       // since this boot, from the same 64-bit clock
void world_cost(int cost);                     // one call: time advances by its table entry
void world_spend_us(uint32_t us);              // time advances by us
void world_serial(const char* text, uint32_t tx_timeout_ms);   // USB, HWCDC
bool world_serial_timeout_ignored();
bool world_fails(const char* call);            // the host made this call fail (fail:...)
uint32_t world_arena_needed();                 // the model's arena, as the host measured it
uint32_t world_random();
[[noreturn]] void world_panic(const char* why); // the chip's panic handler: reboot

void world_uart_write(const uint8_t* bytes, size_t length);   // to the motor module
int world_uart_available();
int world_uart_read(uint8_t* bytes, int length);
void world_uart_begin(uint32_t baud, uint32_t fifo_full, uint32_t timeout_symbols);
bool world_uart_configure(uint32_t fifo_full, uint32_t timeout_symbols);  // after begin only

int world_i2c_transfer(uint32_t timeout_ms);   // endTransmission's code: 0, 2 NACK, 5 timeout
bool world_i2c_stuck();                        // a slave holds SDA low
void world_imu_enable_starts();                // enableReport's request: a NACK may start
void world_wire_released(int released);        // Wire.end (1) or Wire.begin (0)
void world_gpio_write(int pin, int level);
int world_gpio_read(int pin);
bool world_imu_nacking();                      // the BNO085 NACKs now (no time spent)
void world_imu_begun();                        // begin_I2C reset the sensor: reports off
void world_imu_enable(uint32_t period_us);
bool world_imu_pending();
bool world_imu_pop(float quat_wxyz[4], float gyro[3]);
bool world_imu_take_prodid_loss();             // a product-ID reply lost (once per count)
bool world_imu_take_reset();                   // the sensor reset since last asked
void world_imu_read_hook();                    // the bus may stall or hang here (faults)

typedef void (*world_recv_cb)(const uint8_t* mac, const uint8_t* data, int length);
void world_radio_register(world_recv_cb cb);
void world_radio_send(const uint8_t* data, int length);
void world_critical(int enter);

void world_wdt_configure(uint32_t timeout_ms);
void world_wdt_add();
void world_wdt_feed();
int world_reset_reason();                      // 0 power on, 1 panic, 2 task watchdog

void world_infer(const void* model, const int8_t* input, int8_t* output);
}
