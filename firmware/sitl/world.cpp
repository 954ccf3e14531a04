// world.cpp: the simulated world the host-compiled rock.ino runs in (firmware/README.md, "The
// firmware in the loop").
// Virtual time advances only by the cost of each call the sketch makes (world_cost, the table
// firmware.FIRMWARE_BUDGET_US). The sketch runs as a coroutine (ucontext): it runs until the host's
// horizon, then the host steps the physics and sets the sensors, and resumes it. The motor module,
// the BNO085 and the radio live here, so they outlive a reboot of the sketch.
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <ucontext.h>

#include <deque>
#include <set>
#include <string>
#include <vector>

#include "world.h"

namespace {

struct TimedByte { uint64_t t_us; uint8_t value; };
struct Report { float quat[4]; float gyro[3]; };
struct Packet { uint64_t t_us; std::vector<uint8_t> bytes; };
enum State { IDLE, RUNNING, INFERENCE, SETUP_DONE, DEAD };

// Time and the coroutine.
uint64_t now_us = 0, boot_us = 0, horizon_us = 0, first_loop_us = 0, loops = 0;
uint32_t costs[SITL_COST_COUNT];
ucontext_t host_context, sketch_context;
std::vector<char> stack;
State state = IDLE;
bool in_sketch = false, in_callback = false;
void (*sketch_setup)() = nullptr;
void (*sketch_loop)() = nullptr;
std::string serial_text, panic_text;
bool serial_host_stalled = false, serial_connected = true;   // the USB host, and HWCDC's view of it
bool serial_timeout_ignored = false;                          // a sketch that never set its timeout
std::set<std::string> failing;                                // calls that return their failure
uint32_t arena_needed = 0, arena_extra = 0;                   // what AllocateTensors needs
uint64_t clock_offset_us = 0;                                 // micros() at boot: a wrap on command
size_t serial_tx_used = 0;
int reset_reason = 0, boots = 0;
uint64_t random_state = 0x9E3779B97F4A7C15ull;

// The world's physical state, set by the host at each physics step.
float world_quat[4] = {1, 0, 0, 0}, world_gyro[3] = {0, 0, 0};
float world_motor_angle = 0, world_motor_velocity = 0, world_battery_v = 22.2f;

// The motor module (Vertiq, servo firmware): its UART both ways, its mode and its own timeout.
std::deque<TimedByte> to_module, to_robot;
uint64_t robot_line_free_us = 0, module_line_free_us = 0, module_heard_us = 0;
std::vector<uint8_t> module_frame;
bool module_driving = false, module_ever_heard = false;
float module_volts = 0, module_timeout_s = 0, module_saved_timeout_s = 0;
uint32_t module_timeouts = 0, motor_saves = 0, motor_latency_us = 0;
// The robot's UART receiver, as arduino-esp32 3.x's driver delivers (HardwareSerial.cpp, begin():
// "if (!_rxFIFOFull) { ... if (baud > 57600 ...) fifoFull = 120; }", _rxTimeout(2)): a byte that
// arrives waits in the hardware FIFO, invisible to available(), until the FIFO holds rx_full
// bytes or the line has been idle for rx_timeout symbols (10 bits each at the baud rate).
std::deque<TimedByte> rx_fifo, rx_ring;
uint32_t uart_baud = 115200, rx_full = 120, rx_timeout_symbols = 2;
bool uart_begun = false, uart_config_ignored = false;

// The BNO085: present, reports every period while enabled, faults by time.
bool imu_present = true, imu_enabled = false, imu_reset_flag = false, imu_quantize = true;
uint32_t imu_period_us = 4000;
uint64_t imu_next_us = 0, imu_anchor_us = 0;
uint64_t imu_nack_from_us = 0, imu_nack_until_us = 0, imu_stall_from_us = ~0ull;
uint64_t imu_stall_until_us = ~0ull, imu_reset_at_us = ~0ull, stretch_at_us = ~0ull;
uint64_t hang_at_us = ~0ull;
int imu_lose_prodid = 0;                                      // product-ID replies to lose
uint32_t imu_nack_on_enable_us = 0;                           // the next enable: NACKed this long
// The I2C bus: a slave holding SDA low answers every transfer with Wire's timeout (its driver's
// ESP_ERR_TIMEOUT, endTransmission 5) until SCL is clocked with the driver released (Wire.end):
// the slave lets go within 9 pulses (it finishes the byte it was sending).
bool sda_stuck = false, wire_released = false, scl_level = true;
int scl_pulses = 0;
uint32_t stretch_us = 0;
std::deque<Report> imu_queue;

// ESP-NOW, the task watchdog, inference.
world_recv_cb radio_cb = nullptr;
std::deque<Packet> radio_in;
std::vector<Packet> radio_out;
int critical_depth = 0;
uint32_t wdt_timeout_ms = 0;
bool wdt_subscribed = false;
uint64_t wdt_fed_us = 0;
const void* infer_model = nullptr;
int8_t infer_input[64], infer_output = 0;

const uint8_t STATION_MAC[6] = {0x24, 0x6F, 0x28, 0x00, 0x00, 0x01};

float quantize(float x, int bits) { return bits ? roundf(x * (1 << bits)) / (1 << bits) : x; }

void reply_float(uint8_t type, uint8_t sub, float value, uint64_t at_us) {
  uint8_t frame[11] = {0x55, 6, type, sub, (uint8_t)((0 << 2) | 3)};
  memcpy(frame + 5, &value, 4);
  const uint16_t crc = sitl_crc16(frame + 1, 8);
  frame[9] = (uint8_t)(crc & 0xFF);
  frame[10] = (uint8_t)(crc >> 8);
  uint64_t t = at_us + costs[SITL_COST_motor_latency] + motor_latency_us;
  if (t < module_line_free_us) t = module_line_free_us;
  for (uint8_t byte : frame) to_robot.push_back({t += costs[SITL_COST_uart_byte], byte});
  module_line_free_us = t;
}

// One whole packet from the robot, at its arrival time.
void module_handle(const std::vector<uint8_t>& f, uint64_t t_us) {
  module_heard_us = t_us;
  module_ever_heard = true;
  const uint8_t type = f[2], sub = f[3], access = f[4] & 3;
  float value = 0;
  if (f.size() >= 9 + 2) memcpy(&value, &f[5], 4);
  if (type == 59 && sub == 2 && access == 1) module_driving = false;                // coast
  if (type == 59 && sub == 10 && access == 1) { module_driving = true; module_volts = value; }
  if (type == 59 && sub == 8 && access == 1) module_timeout_s = value;
  if (type == 59 && sub == 8 && access == 2) { module_saved_timeout_s = module_timeout_s;
                                                motor_saves++; }                   // its flash
  if (type == 59 && sub == 8 && access == 0) reply_float(59, 8, module_timeout_s, t_us);
  if (type == 59 && sub == 11 && access == 0) reply_float(59, 11, world_motor_angle, t_us);
  if (type == 59 && sub == 12 && access == 0) reply_float(59, 12, world_motor_velocity, t_us);
  if (type == 69 && sub == 0 && access == 0) reply_float(69, 0, world_battery_v, t_us);
}

// Everything due by now: bytes into the module, its own timeout, IMU reports, radio packets.
void settle() {
  while (!to_module.empty() && to_module.front().t_us <= now_us) {
    const TimedByte b = to_module.front();
    to_module.pop_front();
    if (module_frame.empty() && b.value != 0x55) continue;
    module_frame.push_back(b.value);
    if (module_frame.size() >= 2 && module_frame.size() == (size_t)module_frame[1] + 5) {
      const uint16_t crc = sitl_crc16(&module_frame[1], module_frame[1] + 2);
      if ((crc & 0xFF) == module_frame[module_frame.size() - 2] &&
          (crc >> 8) == module_frame[module_frame.size() - 1])
        module_handle(module_frame, b.t_us);
      module_frame.clear();
    }
  }
  if (module_driving && module_timeout_s > 0 &&
      now_us - module_heard_us > (uint64_t)(module_timeout_s * 1e6)) {
    module_driving = false;                                     // the module's own guard
    module_timeouts++;
  }
  if (now_us >= imu_reset_at_us) {                              // the sensor resets itself
    imu_reset_at_us = ~0ull;
    imu_enabled = false;
    imu_reset_flag = true;
    imu_queue.clear();
  }
  while (imu_enabled && imu_next_us <= now_us) {
    const bool stalled = imu_next_us >= imu_stall_from_us && imu_next_us < imu_stall_until_us;
    if (!stalled) {
      Report r;
      for (int k = 0; k < 4; ++k) r.quat[k] = quantize(world_quat[k], imu_quantize ? 14 : 0);
      for (int k = 0; k < 3; ++k) r.gyro[k] = quantize(world_gyro[k], imu_quantize ? 10 : 0);
      imu_queue.push_back(r);
      if (imu_queue.size() > 8) imu_queue.pop_front();          // the sensor's FIFO overflows
    }
    imu_next_us += imu_period_us;
  }
  while (in_sketch && !in_callback && critical_depth == 0 && radio_cb && !radio_in.empty() &&
         radio_in.front().t_us <= now_us) {
    const Packet p = radio_in.front();
    radio_in.pop_front();
    in_callback = true;                                         // the WiFi task preempts loop()
    radio_cb(STATION_MAC, p.bytes.data(), (int)p.bytes.size());
    in_callback = false;
  }
}

void yield_to_host() {
  in_sketch = false;
  swapcontext(&sketch_context, &host_context);
  in_sketch = true;
}

void advance(uint64_t us) {
  if (in_callback || !in_sketch) return;                        // a callback costs nothing here
  uint64_t target = now_us + us;
  while (true) {
    const uint64_t step_to = target < horizon_us ? target : horizon_us;
    if (step_to > now_us) now_us = step_to;
    settle();
    if (wdt_subscribed && now_us - wdt_fed_us > (uint64_t)wdt_timeout_ms * 1000) {
      reset_reason = 2;
      world_panic("task watchdog got triggered: the loop task did not reset it in time");
    }
    if (now_us >= target && now_us < horizon_us) return;
    if (now_us >= horizon_us) yield_to_host();
    if (now_us >= target) return;
  }
}

void sketch_main() {
  in_sketch = true;
  advance(costs[SITL_COST_boot]);
  sketch_setup();
  first_loop_us = now_us;
  state = SETUP_DONE;
  yield_to_host();                                              // the host may line up its grid
  for (;;) {
    loops++;
    sketch_loop();
  }
}

}  // namespace

// The sketch's side (world.h).
extern "C" {
// arduino-esp32's micros() and millis() both truncate the 64-bit esp_timer_get_time(): micros()
// wraps at 2^32 us (71.6 minutes), millis() at 2^32 ms (49.7 days).
uint32_t world_micros() { return (uint32_t)(now_us - boot_us + clock_offset_us); }
uint32_t world_millis() { return (uint32_t)((now_us - boot_us + clock_offset_us) / 1000); }
void world_cost(int cost) { advance(costs[cost]); }
void world_spend_us(uint32_t us) { advance(us); }
// USB serial as arduino-esp32 3.x's HWCDC writes it (cores/esp32/HWCDC.cpp, write): a host that
// reads takes every byte; one attached but not reading fills the 256-byte TX ring, and the write
// that does not fit waits up to tx_timeout_ms (100 by default), then marks the port disconnected,
// and later writes drop at once until the host reads again.
void world_serial(const char* text, uint32_t tx_timeout_ms) {
  const size_t n = strlen(text);
  world_cost(SITL_COST_serial_write);
  if (!serial_host_stalled) { serial_text += text; return; }
  if (!serial_connected) return;
  if (serial_tx_used + n <= 256) { serial_tx_used += n; serial_text += text; return; }
  world_spend_us(tx_timeout_ms * 1000);
  serial_connected = false;
}
bool world_serial_timeout_ignored() { return serial_timeout_ignored; }
bool world_fails(const char* call) { return failing.count(call) > 0; }
uint32_t world_arena_needed() { return arena_needed + arena_extra; }
uint32_t world_random() {
  random_state ^= random_state << 13; random_state ^= random_state >> 7;
  random_state ^= random_state << 17;
  return (uint32_t)random_state;
}
void world_panic(const char* why) {
  panic_text = why;
  if (reset_reason == 0) reset_reason = 1;
  state = DEAD;
  in_sketch = false;
  swapcontext(&sketch_context, &host_context);
  abort();                                                      // never resumed
}

void world_uart_write(const uint8_t* bytes, size_t length) {
  uint64_t t = robot_line_free_us > now_us ? robot_line_free_us : now_us;
  for (size_t i = 0; i < length; ++i)
    to_module.push_back({t += costs[SITL_COST_uart_byte], bytes[i]});
  robot_line_free_us = t;
}
// The driver's receive path up to now: bytes into the FIFO, the FIFO into the ring buffer when it
// reaches rx_full or the line has been idle for rx_timeout_symbols (0: no idle release).
void uart_receive() {
  const uint64_t idle_us = (uint64_t)rx_timeout_symbols * 10 * 1000000 / uart_baud;
  auto release = [] { for (const TimedByte& b : rx_fifo) rx_ring.push_back(b); rx_fifo.clear(); };
  while (!to_robot.empty() && to_robot.front().t_us <= now_us) {
    const TimedByte b = to_robot.front();
    to_robot.pop_front();
    if (!rx_fifo.empty() && idle_us && b.t_us > rx_fifo.back().t_us + idle_us) release();
    if (!uart_begun) continue;                                  // no driver yet: the byte is lost
    rx_fifo.push_back(b);
    if (rx_fifo.size() >= rx_full) release();
  }
  if (!rx_fifo.empty() && idle_us && now_us >= rx_fifo.back().t_us + idle_us) release();
}
int world_uart_available() {
  settle();
  uart_receive();
  return (int)rx_ring.size();
}
int world_uart_read(uint8_t* bytes, int length) {
  world_uart_available();
  int n = 0;
  while (n < length && !rx_ring.empty()) {
    bytes[n++] = rx_ring.front().value;
    rx_ring.pop_front();
  }
  return n;
}
void world_uart_begin(uint32_t baud, uint32_t fifo_full, uint32_t timeout_symbols) {
  uart_baud = baud ? baud : 115200;
  rx_full = fifo_full ? fifo_full : (baud > 57600 ? 120 : 1);
  rx_timeout_symbols = timeout_symbols;
  uart_begun = true;
}
bool world_uart_configure(uint32_t fifo_full, uint32_t timeout_symbols) {
  if (!uart_begun) return false;                                // uart NULL before begin()
  if (uart_config_ignored) return true;                         // a sketch without the call
  rx_full = fifo_full;
  rx_timeout_symbols = timeout_symbols;
  return true;
}

bool world_i2c_stuck() { return sda_stuck; }
void world_imu_enable_starts() {                                // a NACK right after the probe
  if (!imu_nack_on_enable_us) return;
  imu_nack_from_us = now_us;
  imu_nack_until_us = now_us + imu_nack_on_enable_us;
  imu_nack_on_enable_us = 0;
}
int world_i2c_transfer(uint32_t timeout_ms) {
  if (sda_stuck) { world_spend_us(timeout_ms * 1000); return 5; }   // ESP_ERR_TIMEOUT
  world_cost(SITL_COST_i2c_probe);
  return world_imu_nacking() ? 2 : 0;                             // NACK: ESP_FAIL
}
void world_wire_released(int released) { wire_released = released != 0; }
void world_gpio_write(int pin, int level) {
  if (pin != 6) return;                                           // D5, SCL
  if (wire_released && scl_level && !level && sda_stuck && ++scl_pulses >= 9) sda_stuck = false;
  scl_level = level != 0;
}
int world_gpio_read(int pin) { return pin == 5 ? !sda_stuck : 1; }   // D4, SDA (pulled up)
bool world_imu_nacking() {
  return !imu_present || (now_us >= imu_nack_from_us && now_us < imu_nack_until_us);
}
void world_imu_begun() { imu_enabled = false; imu_queue.clear(); imu_reset_flag = true; }
void world_imu_enable(uint32_t period_us) {
  imu_enabled = true;
  imu_period_us = period_us;
  // reports on the anchor's grid (sitl_set lines them up with the steps for a comparison)
  const uint64_t after = now_us + period_us;
  imu_next_us = after <= imu_anchor_us ? imu_anchor_us
              : imu_anchor_us + ((after - imu_anchor_us + period_us - 1) / period_us) * period_us;
}
bool world_imu_pending() { settle(); return !imu_queue.empty(); }
bool world_imu_pop(float quat[4], float gyro[3]) {
  if (imu_queue.empty()) return false;
  memcpy(quat, imu_queue.front().quat, sizeof(float) * 4);
  memcpy(gyro, imu_queue.front().gyro, sizeof(float) * 3);
  imu_queue.pop_front();
  return true;
}
bool world_imu_take_prodid_loss() {
  if (imu_lose_prodid <= 0) return false;
  imu_lose_prodid--;
  return true;
}
bool world_imu_take_reset() { const bool r = imu_reset_flag; imu_reset_flag = false; return r; }
void world_imu_read_hook() {
  if (now_us >= stretch_at_us) { stretch_at_us = ~0ull; advance(stretch_us); }
  if (now_us >= hang_at_us) {                                   // a driver that never returns
    hang_at_us = ~0ull;
    for (;;) advance(100);
  }
}

void world_radio_register(world_recv_cb cb) { radio_cb = cb; }
void world_radio_send(const uint8_t* data, int length) {
  radio_out.push_back({now_us, std::vector<uint8_t>(data, data + length)});
  world_cost(SITL_COST_radio_send);
}
void world_critical(int enter) { critical_depth += enter ? 1 : -1; if (!enter) settle(); }

void world_wdt_configure(uint32_t timeout_ms) { wdt_timeout_ms = timeout_ms; }
void world_wdt_add() { wdt_subscribed = true; wdt_fed_us = now_us; }
void world_wdt_feed() { wdt_fed_us = now_us; }
int world_reset_reason() { return reset_reason; }

void world_infer(const void* model, const int8_t* input, int8_t* output) {
  infer_model = model;
  memcpy(infer_input, input, 45);
  state = INFERENCE;
  yield_to_host();                                              // the host runs the model
  *output = infer_output;
}
}

// The host's side (firmware/sitl/__init__.py, through ctypes).
extern "C" {
const char* sitl_cost_name(int k) {
  static const char* names[] = {
#define SITL_NAME(name) #name,
    SITL_COSTS(SITL_NAME)
  };
  return k >= 0 && k < SITL_COST_COUNT ? names[k] : nullptr;
}
void sitl_set_cost(int k, uint32_t us) { if (k >= 0 && k < SITL_COST_COUNT) costs[k] = us; }

// A power-on of everything: the module forgets its unsaved settings, the sensor its reports.
void sitl_power_on() {
  now_us = boot_us = horizon_us = first_loop_us = loops = 0;
  random_state = 0x9E3779B97F4A7C15ull;
  state = IDLE; serial_text.clear(); panic_text.clear(); reset_reason = 0; boots = 0;
  serial_host_stalled = serial_timeout_ignored = false; serial_connected = true; serial_tx_used = 0;
  failing.clear();
  arena_needed = arena_extra = 0;
  clock_offset_us = 0;
  to_module.clear(); to_robot.clear(); module_frame.clear(); radio_in.clear(); radio_out.clear();
  robot_line_free_us = module_line_free_us = module_heard_us = 0;
  module_driving = module_ever_heard = false;
  module_volts = module_timeout_s = module_saved_timeout_s = 0;
  module_timeouts = motor_saves = 0;
  rx_fifo.clear(); rx_ring.clear(); uart_begun = uart_config_ignored = false;
  imu_enabled = imu_reset_flag = false; imu_queue.clear(); imu_anchor_us = 0;
  radio_cb = nullptr; critical_depth = 0; wdt_subscribed = false; wdt_timeout_ms = 0;
  imu_present = imu_quantize = true;
  imu_nack_from_us = imu_nack_until_us = 0;
  imu_stall_from_us = imu_stall_until_us = imu_reset_at_us = stretch_at_us = hang_at_us = ~0ull;
  stretch_us = motor_latency_us = 0;
  imu_lose_prodid = 0;
  sda_stuck = wire_released = false; scl_level = true; scl_pulses = 0;
  imu_nack_on_enable_us = 0;
}

// Starts (or restarts) the sketch: its setup() then loop() forever, from a fresh copy.
void sitl_boot(void (*setup)(), void (*loop)()) {
  sketch_setup = setup;
  sketch_loop = loop;
  boot_us = now_us;
  first_loop_us = loops = 0;
  radio_cb = nullptr; critical_depth = 0; wdt_subscribed = false; in_callback = false;
  to_robot.clear(); rx_fifo.clear(); rx_ring.clear();           // the UART's buffers are gone
  uart_begun = false;
  stack.assign(1 << 20, 0);
  getcontext(&sketch_context);
  sketch_context.uc_stack.ss_sp = stack.data();
  sketch_context.uc_stack.ss_size = stack.size();
  sketch_context.uc_link = nullptr;
  makecontext(&sketch_context, sketch_main, 0);
  state = RUNNING;
  boots++;
}

// Runs the sketch until t_us (world time). 0: reached; 1: an inference waits (sitl_infer_*);
// 2: the sketch panicked (sitl_text 'panic') and waits for sitl_boot; 3: setup() has returned.
int sitl_run_until(uint64_t t_us) {
  if (state == DEAD) return 2;
  if (state == IDLE) { now_us = t_us; settle(); return 0; }
  horizon_us = t_us;
  const bool waiting = state == INFERENCE || state == SETUP_DONE;
  if (now_us >= horizon_us && !waiting) return 0;
  state = RUNNING;
  swapcontext(&host_context, &sketch_context);
  return state == DEAD ? 2 : state == INFERENCE ? 1 : state == SETUP_DONE ? 3 : 0;
}

uint64_t sitl_now() { return now_us; }
uint64_t sitl_first_loop() { return first_loop_us; }
uint64_t sitl_loops() { return loops; }
int sitl_boots() { return boots; }

void sitl_set_world(const float quat[4], const float gyro[3], float motor_angle,
                    float motor_velocity, float battery_v) {
  settle();                                                     // what was due saw the old state
  memcpy(world_quat, quat, sizeof(world_quat));
  memcpy(world_gyro, gyro, sizeof(world_gyro));
  world_motor_angle = motor_angle;
  world_motor_velocity = motor_velocity;
  world_battery_v = battery_v;
}

// The module's output now: 1 and the volts while it drives, 0 while it coasts.
int sitl_motor(float* volts) {
  settle();
  *volts = module_volts;
  return module_driving ? 1 : 0;
}
uint32_t sitl_module_timeouts() { return module_timeouts; }
uint32_t sitl_module_saves() { return motor_saves; }
float sitl_module_timeout_s() { return module_timeout_s; }

const void* sitl_infer_model() { return infer_model; }
const int8_t* sitl_infer_input() { return infer_input; }
void sitl_infer_output(int8_t q) { infer_output = q; }

void sitl_radio_deliver(const uint8_t* data, int length, uint64_t at_us) {
  Packet p = {at_us, std::vector<uint8_t>(data, data + length)};
  auto it = radio_in.begin();
  while (it != radio_in.end() && it->t_us <= at_us) ++it;
  radio_in.insert(it, p);
}
// The oldest telemetry packet not yet taken: its length (0: none), bytes and time.
int sitl_radio_take(uint8_t* out, int capacity, uint64_t* at_us) {
  if (radio_out.empty()) return 0;
  const Packet p = radio_out.front();
  radio_out.erase(radio_out.begin());
  const int n = (int)p.bytes.size() < capacity ? (int)p.bytes.size() : capacity;
  memcpy(out, p.bytes.data(), n);
  *at_us = p.t_us;
  return n;
}

// Serial output since last asked ('serial'), or why the sketch panicked ('panic').
const char* sitl_text(const char* which) {
  static std::string out;
  out = strcmp(which, "panic") == 0 ? panic_text : serial_text;
  if (strcmp(which, "serial") == 0) serial_text.clear();
  return out.c_str();
}

// Faults and settings by name, times in world microseconds (sitl.Sitl documents them).
int sitl_set(const char* name, double value) {
  const uint64_t t = value < 0 ? ~0ull : (uint64_t)value;
  const std::string n = name;
  if (n == "imu_present") imu_present = value != 0;
  else if (n == "imu_quantize") imu_quantize = value != 0;
  else if (n == "imu_anchor_us") {                               // reports from t on its grid
    imu_anchor_us = t;
    if (imu_enabled) imu_next_us = t >= now_us ? t
        : t + ((now_us - t + imu_period_us - 1) / imu_period_us) * imu_period_us;
  }
  else if (n == "imu_nack_from_us") imu_nack_from_us = t;
  else if (n == "imu_nack_until_us") imu_nack_until_us = t;
  else if (n == "imu_stall_from_us") imu_stall_from_us = t;
  else if (n == "imu_stall_until_us") imu_stall_until_us = t;
  else if (n == "imu_reset_at_us") imu_reset_at_us = t;
  else if (n == "stretch_at_us") stretch_at_us = t;
  else if (n == "stretch_us") stretch_us = (uint32_t)value;
  else if (n == "hang_at_us") hang_at_us = t;
  else if (n == "imu_lose_prodid") imu_lose_prodid = (int)value;
  else if (n == "imu_nack_on_enable_us") imu_nack_on_enable_us = (uint32_t)value;
  else if (n == "sda_stuck") { sda_stuck = value != 0; scl_pulses = 0; }
  else if (n == "arena_needed_bytes") arena_needed = (uint32_t)value;
  else if (n == "arena_extra_bytes") arena_extra = (uint32_t)value;
  else if (n == "clock_offset_us") clock_offset_us = (uint64_t)value;
  else if (n == "motor_latency_us") motor_latency_us = (uint32_t)value;
  else if (n == "uart_config_ignored") uart_config_ignored = value != 0;
  else if (n == "serial_timeout_ignored") serial_timeout_ignored = value != 0;
  else if (n.rfind("fail:", 0) == 0) {                          // fail:<call>, 1 fails, 0 not
    if (value != 0) failing.insert(n.substr(5)); else failing.erase(n.substr(5));
  }
  else if (n == "serial_host_stalled") {                        // attached, not reading (or again)
    serial_host_stalled = value != 0;
    serial_connected = true;
    serial_tx_used = 0;
  }
  else if (n == "module_saved_timeout_s") module_saved_timeout_s = module_timeout_s = (float)value;
  else if (n == "motor_reset") {                                // it forgets what was not saved
    module_driving = false;
    module_timeout_s = module_saved_timeout_s;
  }
  else return 0;
  return 1;
}
}
