// rock.ino: ROCK's firmware for the Seeed XIAO ESP32S3 (Arduino framework, board package "esp32
// by Espressif"). Every control period (ROCK_CONTROL_PERIOD_US, 12 ms, the simulator's) it asks the
// Vertiq module for velocity, angle and battery voltage, drains the BNO085 while the module
// answers, builds the observation (rock_core.h, equal to robot.py by tests/test_firmware.py),
// runs the int8 policy or the projection controller, and commands the motor voltage with the
// simulator's velocity loop. The safety rules (radio watchdog, stale sensors, battery cutoff,
// replayed packets, jump abort, step schedule) are rock_core.h's pure functions, played along a
// timeline by tests/test_firmware_safety.py. Wiring, libraries, pairing, timing: the README.
#include <Arduino.h>
#include <WiFi.h>
#include <Wire.h>
#include <esp_now.h>
#include <esp_random.h>
#include <esp_system.h>
#include <esp_task_wdt.h>

#include <Adafruit_BNO08x.h>
#include <iq_module_communication.hpp>

#include "tensorflow/lite/micro/micro_interpreter.h"
#include "tensorflow/lite/micro/micro_mutable_op_resolver.h"
#include "tensorflow/lite/schema/schema_generated.h"
#ifndef TFLITE_SCHEMA_VERSION     // tensorflow/lite/version.h's, which TFLite Micro does not ship
#define TFLITE_SCHEMA_VERSION 3
#endif

#include "model_data.h"
#include <rock_core.h>

// Pins of the XIAO ESP32S3: Vertiq module on UART1 (D7 = RX, D6 = TX), BNO085 on I2C (D4 = SDA,
// D5 = SCL). 400 kHz I2C: the BNO085's fast mode; at 100 kHz the IMU reads of one step would take
// about 8 ms of the 12 (README, timing budget).
static const int PIN_IQ_RX = D7;
static const int PIN_IQ_TX = D6;
static const int PIN_IMU_SDA = D4;
static const int PIN_IMU_SCL = D5;
static const uint32_t I2C_HZ = 400000;
static const uint16_t I2C_TIMEOUT_MS = 5;       // a hung bus costs a step, not Wire's 50 ms
static const int IMU_MAX_READS = 8;             // 3 reports are due per step; more means a fault
// The task watchdog restarts the ESP32 when loop() has not come round for this long; the motor
// module's own timeout (ROCK_MOTOR_TIMEOUT_S) has coasted the motor by then.
static const uint32_t LOOP_WATCHDOG_MS = 200;
// From power-on until setup() ends, and around a later start of the IMU, the limit is this: above
// begin_I2C's 0.35 s (its resets, delay(300) and the reset advert) and setup()'s waits, while
// sh2's product-ID exchange, which has no timeout, can hang begin_I2C for ever.
static const uint32_t BOOT_WATCHDOG_MS = 2000;
static const uint32_t IMU_RETRY_MS = 1000;      // a missing BNO085 is looked for this often
// The robot drives only while the module's timeout was read back as set within this time (it is
// sent and read back every second).
static const uint32_t MOTOR_GUARD_MAX_AGE_MS = 2500;

static const uint8_t espnow_pmk[ROCK_KEY_BYTES] = ROCK_ESPNOW_PMK;
static const uint8_t espnow_lmk[ROCK_KEY_BYTES] = ROCK_ESPNOW_LMK;

static Adafruit_BNO08x imu(-1);
// The Vertiq packets are pumped by hand through the library's GenericInterface (IqSerial::get would
// block up to 10 ms per value): ask at the step start, collect the replies while the IMU is read.
static GenericInterface motor_com;
static MultiTurnAngleControlClient motor(0);
static PowerMonitorClient power(0);

alignas(16) static uint8_t tensor_arena[ROCK_ARENA_BYTES];
static tflite::MicroMutableOpResolver<ROCK_MODEL_OP_COUNT> resolver;
static tflite::MicroInterpreter* interpreter = nullptr;
static bool policy_ready = false;               // false: never touch the interpreter

// The radio link, written by the ESP-NOW callback (WiFi task, core 0), read by loop() (core 1).
static portMUX_TYPE link_lock = portMUX_INITIALIZER_UNLOCKED;
static RockLink radio_link;
// Until a packet comes the observation holds full stick along +x, as RockEnv.reset with a centred
// stick does.
static RockCommand command = {ROCK_MODE_STOP, {1.0f, 0.0f}, false, 0, 0, ROCK_PACKET_VERSION};
static volatile bool old_station_heard = false;

static const char* refusal = nullptr;           // why the robot refuses to run, or nullptr
static RockSchedule schedule = {false, 0, 0};
static RockFreshness imu_fresh = {false, 0}, motor_fresh = {false, 0};
static RockBattery battery;
static RockJump jump_state = {ROCK_JUMP_IDLE, 0};
static RockProjection projection = {0.0f, false};
static RockRecovery recovery = {0, 0, 0, 0, 0, false};   // rock_core.h, ROCK_RECOVERY

static float quat[4] = {1, 0, 0, 0};
static float gyro[3] = {0, 0, 0};
static float motor_angle = 0.0f, motor_velocity = 0.0f;
static float obs[ROCK_OBS_SIZE];
static bool history_empty = true;
static float last_action = 0.0f;
static uint8_t last_mode = ROCK_MODE_STOP;
// The policy's last action, held on a step that cannot fit an inference (loop()); a new mode
// forgets it.
static float policy_action = 0.0f;
static bool policy_has_action = false;

// The IMU's state. The library decodes every report into the last sh2_SensorValue_t given to
// getSensorEvent, also inside enableReport while it retries a NACKed write; so that is this one,
// for the whole run, given before the first enable (until then the library's pointer is NULL).
static sh2_SensorValue_t imu_value;
static bool imu_found = false;                  // begin_I2C succeeded: the transport is open
static bool wire_started = false;               // Wire.begin succeeded
static bool imu_reports_on = false;             // the report is on since the sensor's last reset

// The motor module's state: its timeout read back, replies that came after the wait, and steps
// whose velocity or angle did not come within it.
static bool motor_guard_seen = false;
static uint32_t motor_guard_ms = 0;
static uint32_t late_motor_replies = 0, motor_missed = 0;

// Says why the robot does not drive, once every two seconds at most per reason.
static void say_now_and_then(uint32_t* last_ms, const char* text) {
  const uint32_t now_ms = millis();
  if (*last_ms != 0 && now_ms - *last_ms < 2000) return;
  *last_ms = now_ms == 0 ? 1 : now_ms;
  Serial.println(text);
}

// The motor module.

// When the UART's last queued byte will have left (micros()): a step's requests wait behind it.
static uint32_t tx_free_us = 0;
static const uint32_t UART_BYTE_US = 87;        // 10 bits at 115200 baud

static void motor_send() {
  uint8_t bytes[64];                             // GenericInterface's transmit buffer is 64 bytes
  uint8_t length = 0;
  if (!motor_com.GetTxBytes(bytes, length)) return;
  Serial1.write(bytes, length);
  const uint32_t now_us = micros();
  tx_free_us = ((int32_t)(tx_free_us - now_us) > 0 ? tx_free_us : now_us) + length * UART_BYTE_US;
}

// Coast, never "0 V" or "0 rad/s": 0 V lets the back-EMF brake the pendulum, 0 rad/s holds it.
static void motor_coast() {
  motor.ctrl_coast_.set(motor_com);
  motor_send();
}

static void motor_volts(float volts) {
  motor.ctrl_volts_.set(motor_com, volts);
  motor_send();
}

// The module coasts by itself when it hears nothing for ROCK_MOTOR_TIMEOUT_S: the guard for a hung
// or crashed ESP32. It is set and read back every second (motor_guard_check); save keeps it
// through a module reset, and writes the module's flash.
static void motor_set_timeout(bool save) {
  motor.timeout_.set(motor_com, ROCK_MOTOR_TIMEOUT_S);
  if (save) motor.timeout_.save(motor_com);
  motor.timeout_.get(motor_com);
  motor_send();
}

// A read-back of the timeout confirms the guard; a wrong value is reported (it is sent again).
static void motor_guard_check(uint32_t now_ms) {
  if (!motor.timeout_.IsFresh()) return;
  const float timeout_s = motor.timeout_.get_reply();
  if (fabsf(timeout_s - ROCK_MOTOR_TIMEOUT_S) < 1e-3f) {
    motor_guard_seen = true;
    motor_guard_ms = now_ms;
  } else {
    Serial.printf("rock: the motor module's timeout reads %.3f s, not %.3f\n", timeout_s,
                  ROCK_MOTOR_TIMEOUT_S);
  }
}

static bool motor_guard_ok(uint32_t now_ms) {
  return motor_guard_seen && now_ms - motor_guard_ms < MOTOR_GUARD_MAX_AGE_MS;
}

// Velocity first: it is what the velocity loop needs, and it is answered first.
static void motor_request_observations() {
  motor.obs_angular_velocity_.get(motor_com);
  motor.obs_angular_displacement_.get(motor_com);
  power.volts_.get(motor_com);
  motor_send();
}

// Every complete reply goes to its client entry, which then IsFresh(); never waits.
static void motor_poll() {
  uint8_t bytes[32];                             // the packet finder holds 64 bytes: feed halves
  int available;
  while ((available = Serial1.available()) > 0) {
    const size_t n = Serial1.read(bytes, available < 32 ? available : 32);  // never waits
    motor_com.SetRxBytes(bytes, n);
    uint8_t* packet;
    uint8_t length;
    while (motor_com.PeekPacket(&packet, &length)) {
      motor.ReadMsg(packet, length);
      power.ReadMsg(packet, length);
      motor_com.DropPacket();
    }
  }
}

// At boot only: asks the module's timeout and waits up to 50 ms for its reply (then IsFresh()).
static void motor_ask_timeout() {
  motor.timeout_.get(motor_com);
  motor_send();
  const uint32_t asked_ms = millis();
  while (!motor.timeout_.IsFresh() && millis() - asked_ms < 50) motor_poll();
}

// At boot: the timeout is saved only when the module's differs (then says what it was), so that
// neither every boot nor a reboot loop writes its flash. A module holds its saved value after a
// reset, or the one a boot of this sketch set, which saved it if it differed.
static float motor_save_timeout_if_changed() {
  motor_ask_timeout();
  const float was_s = motor.timeout_.IsFresh() ? motor.timeout_.get_reply() : NAN;
  const bool same = fabsf(was_s - ROCK_MOTOR_TIMEOUT_S) < 1e-3f;   // false for NAN (no reply)
  motor_set_timeout(!same);
  return same ? ROCK_MOTOR_TIMEOUT_S : was_s;
}

// A velocity or angle reply already here at the step start came after the last step's wait: it
// answers that step's request, 12 ms old. It is counted and dropped, so that motor_collect takes
// only this step's replies. (No reply names its request: one later than a whole period would pass.)
static void motor_drop_late_replies() {
  const bool late = motor.obs_angular_velocity_.IsFresh() ||
                    motor.obs_angular_displacement_.IsFresh();
  motor.obs_angular_velocity_.get_reply();
  motor.obs_angular_displacement_.get_reply();
  if (late) late_motor_replies++;
}

// Velocity and angle asked when the line let them out (asked_us), waited for until
// ROCK_MOTOR_REPLY_WAIT_US after it at most. True when both came; a missing one keeps its
// previous value (rock_core's freshness rule decides).
static bool motor_collect(uint32_t asked_us) {
  bool velocity_in = false, angle_in = false;
  while (true) {
    motor_poll();
    if (motor.obs_angular_velocity_.IsFresh()) {
      motor_velocity = motor.obs_angular_velocity_.get_reply();
      velocity_in = true;
    }
    if (motor.obs_angular_displacement_.IsFresh()) {
      motor_angle = motor.obs_angular_displacement_.get_reply();
      angle_in = true;
    }
    if (velocity_in && angle_in) return true;
    if ((uint32_t)(micros() - asked_us) >= ROCK_MOTOR_REPLY_WAIT_US) return false;
  }
}

// The loop task's watchdog (ESP-IDF 5.x): a loop() that hangs restarts the ESP32, whose setup()
// commands coast first. The configuration replaces the core's; the idle tasks are not watched.
// False when it could not be set up: then nothing would restart a hung loop, and the robot refuses
// to drive.
static bool start_watchdog(uint32_t timeout_ms) {
  const esp_task_wdt_config_t config = {timeout_ms, 0, true};
  if (esp_task_wdt_reconfigure(&config) != ESP_OK && esp_task_wdt_init(&config) != ESP_OK)
    return false;
  const esp_err_t added = esp_task_wdt_add(nullptr);
  return added == ESP_OK || added == ESP_ERR_INVALID_ARG;       // INVALID_ARG: already watched
}

static const char* const NO_WATCHDOG =
    "the task watchdog could not be started: a hung loop would never restart";

// The IMU.

// One report, the gyro-integrated rotation vector (GIRV), carries orientation and angular velocity
// from the same instant. The library decodes every report of a transfer into one sh2_SensorValue_t,
// so two reports (rotation vector + gyro) overwrite each other; one report cannot. The GIRV builds
// on the game rotation vector (accelerometer + gyro, no magnetometer): the magnetometer sits
// centimetres from the motor, whose magnets turn with the rotor and whose coils carry amps, so a
// magnetometer-fused heading would swing with the pendulum. The price is a slowly drifting yaw; the
// operator steers by eye, so the joystick's "up" turns slowly with it (README, Hardware).
// True when the report is on. The library's transport retries a NACKed write for as long as the
// sensor NACKs (shtp_send), which would block the loop: the address is probed first, and a NACK
// waits for the next step.
static bool enable_imu_reports() {
  Wire.beginTransmission(BNO08x_I2CADDR_DEFAULT);
  if (Wire.endTransmission() != 0) return false;
  return imu.enableReport(SH2_GYRO_INTEGRATED_RV, ROCK_IMU_PERIOD_US);
}

// begin_I2C, then the decode target and the report. begin_I2C's product-ID exchange has no timeout
// in sh2 (it waits for a reply that may be lost): the task watchdog covers it.
static bool start_imu() {
  imu_found = imu.begin_I2C();
  if (!imu_found) return false;
  imu.getSensorEvent(&imu_value);                // the library's decode target, before any enable
  imu.wasReset();                                // begin_I2C's own reset: the enable follows
  imu_reports_on = enable_imu_reports();
  return true;
}

// A slave holding SDA low (a transfer cut short by a reset or a glitch) makes every transfer time
// out (endTransmission 5; 4 for another bus error), and only clocking SCL until it lets go frees
// the bus: the driver released, up to 9 pulses, a STOP (SDA rising while SCL is high), then Wire
// started again. True when SDA reads high after it and Wire started.
static bool i2c_recover_bus() {
  Wire.end();
  pinMode(PIN_IMU_SDA, INPUT_PULLUP);
  pinMode(PIN_IMU_SCL, OUTPUT_OPEN_DRAIN);
  digitalWrite(PIN_IMU_SCL, HIGH);
  for (int k = 0; k < 9 && digitalRead(PIN_IMU_SDA) == LOW; ++k) {
    digitalWrite(PIN_IMU_SCL, LOW);
    delayMicroseconds(5);
    digitalWrite(PIN_IMU_SCL, HIGH);
    delayMicroseconds(5);
  }
  pinMode(PIN_IMU_SDA, OUTPUT_OPEN_DRAIN);
  digitalWrite(PIN_IMU_SDA, LOW);
  delayMicroseconds(5);
  digitalWrite(PIN_IMU_SDA, HIGH);
  delayMicroseconds(5);
  const bool free = digitalRead(PIN_IMU_SDA) == HIGH;
  wire_started = Wire.begin(PIN_IMU_SDA, PIN_IMU_SCL, I2C_HZ);
  Wire.setTimeOut(I2C_TIMEOUT_MS);
  return free && wire_started;
}

static void read_imu(uint32_t now_ms) {
  static uint32_t said_missing_ms = 0, said_refused_ms = 0, tried_ms = 0, probed_ms = 0;
  if (!imu_found) {                              // no transport: a library call would crash
    say_now_and_then(&said_missing_ms, "rock: no BNO085: the IMU stays stale and the robot "
                                       "coasts (looked for every second; check its wiring)");
    if (now_ms - tried_ms < IMU_RETRY_MS || !wire_started) return;
    tried_ms = now_ms;
    start_watchdog(BOOT_WATCHDOG_MS);            // begin_I2C takes 0.35 s: the step is lost
    if (start_imu()) Serial.println("rock: BNO085 found");
    start_watchdog(LOOP_WATCHDOG_MS);
    return;
  }
  // A stale IMU: its address probed (every 100 ms at most); a held bus is clocked free.
  if (!rock_is_fresh(&imu_fresh, now_ms, ROCK_IMU_STALE_MS) && now_ms - probed_ms >= 100) {
    probed_ms = now_ms;
    Wire.beginTransmission(BNO08x_I2CADDR_DEFAULT);
    const uint8_t bus = Wire.endTransmission();
    if (bus == 4 || bus == 5) {
      Serial.println(i2c_recover_bus() ? "rock: the I2C bus was held (SDA low): clocked free"
                                       : "rock: the I2C bus stays held (SDA low): IMU stale");
      imu_reports_on = false;                    // enabled again at the next step
      return;
    }
  }
  if (imu.wasReset()) imu_reports_on = false;    // the BNO085 forgets its reports when it resets
  if (!imu_reports_on) imu_reports_on = enable_imu_reports();
  if (!imu_reports_on) {
    say_now_and_then(&said_refused_ms, "rock: the BNO085 refuses the report (NACK or no "
                                       "answer): the robot coasts, retrying every step");
    return;
  }
  sh2_SensorValue_t& value = imu_value;
  for (int k = 0; k < IMU_MAX_READS; ++k) {
    // getSensorEvent says "new" for any value whose id is the GIRV's (over I2C that report has no
    // timestamp, so the library tests the id): clear the id first, or the loop never ends.
    value.sensorId = 0;
    if (!imu.getSensorEvent(&value)) break;
    if (value.sensorId != SH2_GYRO_INTEGRATED_RV) continue;
    // The BNO08x reports (i, j, k, real); rock_core.h takes (w, x, y, z).
    quat[0] = value.un.gyroIntegratedRV.real;
    quat[1] = value.un.gyroIntegratedRV.i;
    quat[2] = value.un.gyroIntegratedRV.j;
    quat[3] = value.un.gyroIntegratedRV.k;
    gyro[0] = value.un.gyroIntegratedRV.angVelX;   // rad/s in the sensor frame = body u, v, w;
    gyro[1] = value.un.gyroIntegratedRV.angVelY;   // Q10 fixed point: +-32 rad/s, above the
    gyro[2] = value.un.gyroIntegratedRV.angVelZ;   // observation's clip (24 and 12 rad/s)
    rock_fresh_mark(&imu_fresh, now_ms);
  }
}

// The radio.

static void on_receive(const esp_now_recv_info_t* info, const uint8_t* data, int length) {
  if (memcmp(info->src_addr, ROCK_STATION_MAC, 6) != 0) return;     // only the paired station
  RockCommand parsed;
  if (!rock_parse_command(data, length, &parsed)) return;       // length, magic, version, CRC, mode
  if (parsed.version == 1) { old_station_heard = true; return; }
  const uint32_t now_ms = millis();
  portENTER_CRITICAL(&link_lock);
  if (rock_link_accept(&radio_link, &parsed, now_ms))          // right nonce, newer sequence
    rock_command_obey(&command, &parsed);                       // a centred stick keeps the command
  portEXIT_CRITICAL(&link_lock);
}

static uint32_t telemetry_failures = 0;         // esp_now_send refused (its queue full, ...)

static uint16_t saturate_u16(uint32_t x) { return (uint16_t)(x > 65535 ? 65535 : x); }

static void send_telemetry(uint8_t mode, uint8_t flags, uint32_t nonce, float action,
                           uint32_t sense_us, uint32_t loop_us, uint32_t inference_us) {
  RockTelemetry t = {{'T', 'K'}, ROCK_TELEMETRY_VERSION, mode, flags, nonce, battery.filtered_v,
                     action, motor_velocity, saturate_u16(sense_us), saturate_u16(loop_us),
                     saturate_u16(inference_us), (uint16_t)schedule.overruns,
                     saturate_u16(recovery.fired), (uint8_t)(recovery.gave_up ? 1 : 0),
                     saturate_u16(motor_missed)};
  if (esp_now_send(ROCK_STATION_MAC, (const uint8_t*)&t, sizeof(t)) != ESP_OK)
    telemetry_failures++;                        // never retried in the step; said once a second
}

// A broadcast or placeholder pairing would obey anyone in range: the robot refuses to run on one.
static const char* check_pairing() {
  if (!rock_mac_is_unicast(ROCK_STATION_MAC))
    return "ROCK_STATION_MAC is a broadcast, group or zero address: give deploy.py the station's";
  if (rock_key_is_placeholder(espnow_pmk) || rock_key_is_placeholder(espnow_lmk))
    return "the ESP-NOW keys are placeholders: generate them with deploy.py (README, Pairing)";
  return nullptr;
}

static bool start_radio() {
  if (!WiFi.mode(WIFI_STA)) return false;
  esp_now_peer_info_t peer = {};
  memcpy(peer.peer_addr, ROCK_STATION_MAC, 6);
  memcpy(peer.lmk, espnow_lmk, ROCK_KEY_BYTES);
  peer.channel = 0;                              // the channel the station interface is on
  peer.encrypt = true;
  return esp_now_init() == ESP_OK && esp_now_set_pmk(espnow_pmk) == ESP_OK &&
         esp_now_add_peer(&peer) == ESP_OK;
}

// The policy.

// The weights stay in flash and are read through the cache at every inference: an estimated
// 6.5 ms, so the voltage reaches the module about 10 ms into the 12 ms step (README, "Where the
// model lives"). A copy in internal RAM would need one free block of 280 KB with WiFi up, which
// was not measured; and one place, always the same, gives the policy one delay to be trained for.
#ifdef ROCK_SELFTEST_COUNT
static const int8_t selftest_inputs[ROCK_SELFTEST_COUNT][ROCK_OBS_SIZE] = ROCK_SELFTEST_INPUTS;
static const int8_t selftest_outputs[ROCK_SELFTEST_COUNT] = ROCK_SELFTEST_OUTPUTS;
#endif

// esp-tflite-micro before 1.3.4 computes a per-channel fully-connected layer wrong without an error
// (README, Libraries); the host's outputs for a few inputs catch such a build at boot.
static bool policy_selftest() {
#ifdef ROCK_SELFTEST_COUNT
  int8_t got[ROCK_SELFTEST_COUNT];
  for (int n = 0; n < ROCK_SELFTEST_COUNT; ++n) {
    memcpy(interpreter->input(0)->data.int8, selftest_inputs[n], ROCK_OBS_SIZE);
    if (interpreter->Invoke() != kTfLiteOk) return false;
    got[n] = interpreter->output(0)->data.int8[0];
  }
  return rock_selftest_matches(got, selftest_outputs, ROCK_SELFTEST_COUNT, 1);
#else
  Serial.println("rock: no self-test vectors in rock_config.h: the model's outputs are unchecked");
  return true;
#endif
}

static void setup_policy() {
  const tflite::Model* model = tflite::GetModel(g_rock_model);
  if (model->version() != TFLITE_SCHEMA_VERSION) {
    Serial.printf("rock: the model's schema is version %u, this TFLite Micro reads %d: policy "
                  "mode coasts\n", (unsigned)model->version(), TFLITE_SCHEMA_VERSION);
    return;                                      // policy_ready stays false
  }
  ROCK_REGISTER_OPS(resolver);
  static tflite::MicroInterpreter static_interpreter(model, resolver, tensor_arena,
                                                     ROCK_ARENA_BYTES);
  interpreter = &static_interpreter;
  Serial.printf("rock: model %u B, read from flash\n", g_rock_model_len);
  if (interpreter->AllocateTensors() != kTfLiteOk) {
    Serial.printf("rock: AllocateTensors failed (arena %d B): policy mode coasts\n",
                  ROCK_ARENA_BYTES);
    return;                                      // policy_ready stays false
  }
  if (!policy_selftest()) {
    Serial.println("rock: the model's outputs differ from deploy.py's: policy mode coasts");
    return;
  }
  policy_ready = true;
  Serial.printf("rock: arena %d B used of %d\n", (int)interpreter->arena_used_bytes(),
                ROCK_ARENA_BYTES);
}

// Returns false when Invoke fails; the caller then coasts and the policy is not used again.
static bool run_policy(float* action, uint32_t* inference_us) {
  TfLiteTensor* input = interpreter->input(0);
  for (int k = 0; k < ROCK_OBS_SIZE; ++k)
    input->data.int8[k] = rock_quantize(obs[k], ROCK_INPUT_SCALE, ROCK_INPUT_ZERO_POINT);
  const uint32_t start = micros();
  if (interpreter->Invoke() != kTfLiteOk) return false;
  *inference_us = micros() - start;
  *action = rock_dequantize_action(interpreter->output(0)->data.int8[0]);
  return true;
}

// Setup and the control step.

void setup() {
  // The motor first: a reset ESP32 may leave the module driving the last voltage, and imu.begin_I2C
  // below blocks for about half a second.
  Serial1.begin(115200, SERIAL_8N1, PIN_IQ_RX, PIN_IQ_TX);
  // arduino-esp32 3.x passes received bytes on when 120 wait in the UART's FIFO or the line has
  // been idle for 2 symbols (HardwareSerial::begin above 57600 baud): a step's three replies,
  // back to back, would all come after the last. One byte and one symbol: each reply as it ends.
  const bool uart_ok = Serial1.setRxFIFOFull(1) && Serial1.setRxTimeout(1);
  tx_free_us = micros();                         // the line is free now (micros() need not be 0)
  motor_coast();
  const bool watchdog_ok = start_watchdog(BOOT_WATCHDOG_MS);   // a hang in setup() reboots too
  const float timeout_was_s = motor_save_timeout_if_changed();
  Serial.begin(115200);
  // USB serial (HWCDC) waits up to 100 ms for a host that is attached but not reading, then drops:
  // 0 drops at once, so that no message can stall the loop.
  Serial.setTxTimeoutMs(0);
  if (timeout_was_s != ROCK_MOTOR_TIMEOUT_S)
    Serial.printf("rock: the motor module's timeout was %.3f s (nan: no reply): %.3f s saved\n",
                  timeout_was_s, ROCK_MOTOR_TIMEOUT_S);
  if (!uart_ok)
    Serial.println("rock: the motor UART's receive threshold was refused: its replies may come "
                   "late, and then the robot coasts (motor stale)");
  const esp_reset_reason_t reason = esp_reset_reason();
  if (reason == ESP_RST_TASK_WDT || reason == ESP_RST_PANIC)
    Serial.printf("rock: restarted by the %s\n",
                  reason == ESP_RST_TASK_WDT ? "task watchdog (loop() hung)" : "panic handler");
  rock_battery_init(&battery);
  refusal = check_pairing();
  if (refusal != nullptr) {                      // loop() keeps coasting and says why
    WiFi.mode(WIFI_STA);                         // for the MAC only: no radio is started
    start_watchdog(LOOP_WATCHDOG_MS);            // it refuses already, with or without one
    return;
  }

  // begin_I2C's own Wire.begin() keeps this clock; a bus that does not start leaves no IMU.
  const bool wire_ok = wire_started = Wire.begin(PIN_IMU_SDA, PIN_IMU_SCL, I2C_HZ);
  Wire.setTimeOut(I2C_TIMEOUT_MS);
  if (!wire_ok) Serial.println("rock: Wire.begin failed (I2C pins or driver)");
  if (wire_ok && !start_imu())
    Serial.println("rock: BNO085 not found: the IMU stays stale and the robot does not drive; it "
                   "is looked for every second");

  // The nonce is drawn once the radio is on (esp_random is then a true random number), before any
  // packet can arrive.
  const bool radio_ok = start_radio();
  rock_link_start(&radio_link, esp_random());
  if (!radio_ok || esp_now_register_recv_cb(on_receive) != ESP_OK)
    Serial.println("rock: ESP-NOW start failed: the link stays lost");
  setup_policy();

  motor_ask_timeout();                           // read back the module's timeout
  motor_guard_check(millis());
  if (motor_guard_ok(millis()))
    Serial.printf("rock: motor module timeout %.3f s, read back\n", ROCK_MOTOR_TIMEOUT_S);
  else
    Serial.println("rock: the motor module's timeout is not confirmed: the robot drives only "
                   "once it is read back");
  Serial.printf("rock: robot MAC %s\n", WiFi.macAddress().c_str());
  if (!watchdog_ok || !start_watchdog(LOOP_WATCHDOG_MS)) refusal = NO_WATCHDOG;
}

// Coasts, and says why every two seconds, with the MAC that pairing needs.
static void refuse() {
  static uint32_t last_said_ms = 0;
  motor_coast();
  if (millis() - last_said_ms > 2000) {
    last_said_ms = millis();
    Serial.printf("rock: refusing to run: %s (robot MAC %s)\n", refusal, WiFi.macAddress().c_str());
  }
  delay(50);
}

void loop() {
  esp_task_wdt_reset();
  if (refusal != nullptr) { refuse(); return; }
  static uint8_t telemetry_tick = 0;
  static uint32_t longest_sense_us = 0, longest_loop_us = 0, longest_inference_us = 0;
  static uint32_t steps_since_timeout_sent = 0, late_replies_said = 0, said_guard_ms = 0;
  while (!rock_schedule_due(&schedule, micros())) {}
  const uint32_t start_us = micros();
  rock_schedule_step(&schedule, start_us);
  const uint32_t now_ms = millis();

  // Sense: ask the module, read the IMU while it answers, then collect its replies.
  motor_poll();                                  // last step's battery reply, which comes late
  motor_drop_late_replies();
  motor_guard_check(now_ms);
  const bool battery_in = power.volts_.IsFresh();
  rock_battery_update(&battery, battery_in, battery_in ? power.volts_.get_reply() : 0.0f, now_ms);
  // The last step's command still on the wire (its inference ended late): the requests follow it.
  const bool line_busy = (int32_t)(tx_free_us - micros()) > 0;
  const uint32_t asked_us = line_busy ? tx_free_us : micros();
  motor_request_observations();
  read_imu(now_ms);
  if (motor_collect(asked_us)) rock_fresh_mark(&motor_fresh, now_ms); else motor_missed++;
  const uint32_t sense_us = micros() - start_us;
  if (++steps_since_timeout_sent >= 1000 / ROCK_CONTROL_PERIOD_MS) {
    steps_since_timeout_sent = 0;
    motor_set_timeout(false);
    static uint32_t failures_said = 0;
    if (telemetry_failures != failures_said) {
      failures_said = telemetry_failures;
      Serial.printf("rock: %u telemetry packets refused by ESP-NOW (dropped)\n",
                    (unsigned)telemetry_failures);
    }
    if (late_motor_replies != late_replies_said) {
      late_replies_said = late_motor_replies;
      Serial.printf("rock: %u motor replies came after the %d us wait (dropped)\n",
                    (unsigned)late_motor_replies, ROCK_MOTOR_REPLY_WAIT_US);
    }
  }
  const bool guard_ok = motor_guard_ok(now_ms);
  if (!guard_ok)
    say_now_and_then(&said_guard_ms, "rock: the motor module's timeout is not read back: "
                                     "the robot coasts");

  // The station's command; a lost link gets a new nonce, so nothing from before the loss counts.
  const uint32_t random_nonce = esp_random();
  RockCommand current;
  portENTER_CRITICAL(&link_lock);
  const uint32_t link_ms = millis();
  rock_link_renew_if_lost(&radio_link, link_ms, random_nonce);
  const bool link_alive = rock_link_alive(&radio_link, link_ms);
  const uint32_t nonce = radio_link.nonce;
  current = command;
  portEXIT_CRITICAL(&link_lock);

  const RockInputs inputs = {current.mode, link_alive,
                             rock_is_fresh(&imu_fresh, now_ms, ROCK_IMU_STALE_MS),
                             guard_ok && rock_is_fresh(&motor_fresh, now_ms, ROCK_MOTOR_STALE_MS),
                             policy_ready};
  const RockDecision decision =
      rock_decide(&inputs, &battery, &jump_state, motor_angle, motor_velocity, now_ms);
  const uint8_t mode = decision.mode;
  uint8_t flags = decision.flags;
  if (mode != last_mode) {
    projection.has_previous = false;
    policy_has_action = false;
    last_mode = mode;
  }

  // The observation every step, stopped or not, so that the history is continuous.
  RockState state = {last_action, {current.command[0], current.command[1]},
                     {quat[0], quat[1], quat[2], quat[3]}, {gyro[0], gyro[1], gyro[2]}, motor_angle,
                     motor_velocity};
  float frame[ROCK_OBS_FRAME];
  rock_observation_frame(&state, frame);
  if (history_empty) rock_fill_history(obs, frame); else rock_push_frame(obs, frame);
  history_empty = false;

  // Act: coast unless a driving mode produced a voltage.
  float action = 0.0f, volts = 0.0f;
  bool coast = true;
  uint32_t inference_us = 0;
  // The defined degradation: when the last step's inference left its command on the wire past this
  // step's start (inference plus sensing longer than the period allows), this step holds the
  // policy's last action and commands at once, so that the next step starts clear: the policy runs
  // every other step, the velocity loop every step, every step on fresh motor data.
  static bool said_held = false;
  const bool hold = mode == ROCK_MODE_POLICY && line_busy && policy_has_action;
  if (hold) {
    action = policy_action;
    volts = rock_velocity_loop_volts(action, motor_velocity);
    coast = false;
    if (!said_held) {
      said_held = true;
      Serial.println("rock: inference and sensing overrun the period: the policy runs every "
                     "other step (its action held between)");
    }
  } else if (mode == ROCK_MODE_POLICY) {
    if (run_policy(&action, &inference_us)) {
      policy_action = action;
      policy_has_action = true;
      volts = rock_velocity_loop_volts(action, motor_velocity);
      coast = false;
    } else {
      policy_ready = false;                      // a failed Invoke: coast, and say so from now on
      flags |= ROCK_FLAG_POLICY_FAILED;
      action = 0.0f;
      Serial.println("rock: Invoke failed: policy mode coasts until reboot");
    }
  } else if (mode == ROCK_MODE_PROJECTION) {
    action = rock_projection_action(&projection, frame, ROCK_CONTROL_PERIOD_US * 1e-6f);
    volts = rock_velocity_loop_volts(action, motor_velocity);
    coast = false;
  } else if (mode == ROCK_MODE_JUMP && !decision.jump_coast) {
    volts = rock_clip(decision.jump_volts, -ROCK_VOLTAGE_LIMIT_V, ROCK_VOLTAGE_LIMIT_V);
    coast = false;
  }
  // Stall recovery around either controller (robot.StallRecovery): while a driving mode has the
  // stick deflected it may replace the action by its kick; anything else restarts its clock.
  const bool driving = !coast && (mode == ROCK_MODE_PROJECTION || mode == ROCK_MODE_POLICY);
  const float recovered = rock_recovery_action(&recovery, frame, action,
                                               driving && !current.centred);
  if (recovered != action) {
    action = recovered;
    volts = rock_velocity_loop_volts(action, motor_velocity);
  }
  static bool said_gave_up = false;
  if (recovery.gave_up != said_gave_up) {
    said_gave_up = recovery.gave_up;
    if (said_gave_up) Serial.println("rock: stall recovery gave up: centre the stick to re-arm it");
  }
  // A centred stick: target velocity 0 whatever the controller said, as RockEnv.step holds action
  // 0. The controller still ran, so its state and the step's timing are a driving step's.
  const bool centred = current.centred && driving;
  if (centred) {
    action = 0.0f;
    volts = rock_velocity_loop_volts(action, motor_velocity);
    flags |= ROCK_FLAG_CENTRED;
  }
  if (coast) motor_coast(); else motor_volts(volts);
  last_action = action;

  // Report, about 10 Hz, the longest times since the last report: sensing (until the module's
  // replies were in), the whole step up to the motor command, and inference.
  const uint32_t loop_us = micros() - start_us;
  if (sense_us > longest_sense_us) longest_sense_us = sense_us;
  if (loop_us > longest_loop_us) longest_loop_us = loop_us;
  if (inference_us > longest_inference_us) longest_inference_us = inference_us;
  if (++telemetry_tick >= 8) {
    telemetry_tick = 0;
    send_telemetry(mode, flags, nonce, action, longest_sense_us, longest_loop_us,
                   longest_inference_us);
    longest_sense_us = longest_loop_us = longest_inference_us = 0;
    if (old_station_heard) {
      old_station_heard = false;
      Serial.println("rock: the station sends packet version 1 (no nonce): reflash station.ino");
    }
  }
}
