// station.ino: ROCK's handheld station, a second Seeed XIAO ESP32S3 with a 2-axis joystick and two
// buttons. It sends the stick (the joystick's deflection vector, rock_station_stick) and the mode
// over ESP-NOW at 50 Hz, encrypted and to the paired robot only, and prints the robot's telemetry
// on USB serial. The robot stops when no new packet came for ROCK_LINK_LOST_MS. Packet formats,
// the stick's constants and pairing keys are rock_core.h's and rock_config.h's, the same files the
// robot is built from (firmware/README.md, Pairing).
#include <Arduino.h>
#include <WiFi.h>
#include <esp_now.h>

#include <rock_core.h>

// XIAO ESP32S3 pins (its variants/XIAO_ESP32S3/pins_arduino.h): A0 = GPIO1 and A1 = GPIO2 are ADC1
// channels, D2 = GPIO3, D3 = GPIO4.
static const int PIN_JOY_X = A0, PIN_JOY_Y = A1;        // joystick: up = +y, right = +x
static const int PIN_MODE = D2, PIN_JUMP = D3;          // buttons to ground (internal pull-ups)
static const uint32_t TELEMETRY_LOST_MS = 500;          // after this, the robot's nonce is too old

static const uint8_t robot_mac[6] = ROCK_ROBOT_MAC;     // the robot prints its MAC at boot
static const uint8_t espnow_pmk[ROCK_KEY_BYTES] = ROCK_ESPNOW_PMK;
static const uint8_t espnow_lmk[ROCK_KEY_BYTES] = ROCK_ESPNOW_LMK;

static const char* refusal = nullptr;                   // why the station refuses, or nullptr
static uint8_t mode = ROCK_MODE_STOP;
static uint32_t sequence = 0;

// The robot's latest telemetry, written by the ESP-NOW callback (WiFi task), read by loop().
static portMUX_TYPE telemetry_lock = portMUX_INITIALIZER_UNLOCKED;
static RockTelemetry telemetry;
static uint32_t heard_ms = 0;
static bool heard = false, unprinted = false;

static void on_receive(const esp_now_recv_info_t* info, const uint8_t* data, int length) {
  if (memcmp(info->src_addr, robot_mac, 6) != 0 || length != (int)sizeof(RockTelemetry)) return;
  RockTelemetry t;
  memcpy(&t, data, sizeof(t));
  if (t.magic[0] != 'T' || t.magic[1] != 'K' || t.version != ROCK_TELEMETRY_VERSION) return;
  const uint32_t now_ms = millis();
  portENTER_CRITICAL(&telemetry_lock);
  telemetry = t;
  heard_ms = now_ms;
  heard = unprinted = true;
  portEXIT_CRITICAL(&telemetry_lock);
}

static float axis(int pin) { return (analogRead(pin) - 2048) / 2048.0f; }

static const char* check_pairing() {
  if (!rock_mac_is_unicast(robot_mac))
    return "ROCK_ROBOT_MAC is a broadcast, group or zero address: give deploy.py the robot's MAC";
  if (rock_key_is_placeholder(espnow_pmk) || rock_key_is_placeholder(espnow_lmk))
    return "the ESP-NOW keys are placeholders: generate them with deploy.py (README, Pairing)";
  return nullptr;
}

void setup() {
  Serial.begin(115200);
  pinMode(PIN_MODE, INPUT_PULLUP);
  pinMode(PIN_JUMP, INPUT_PULLUP);
  WiFi.mode(WIFI_STA);
  refusal = check_pairing();
  if (refusal != nullptr) return;
  esp_now_peer_info_t peer = {};
  memcpy(peer.peer_addr, robot_mac, 6);
  memcpy(peer.lmk, espnow_lmk, ROCK_KEY_BYTES);
  peer.encrypt = true;
  if (esp_now_init() != ESP_OK || esp_now_set_pmk(espnow_pmk) != ESP_OK ||
      esp_now_add_peer(&peer) != ESP_OK || esp_now_register_recv_cb(on_receive) != ESP_OK)
    refusal = "ESP-NOW start failed";
}

static void print_telemetry(const RockTelemetry& t) {
  Serial.printf("mode %u flags 0x%02x battery %.2f V action %+.3f motor %+.1f rad/s sense %u us "
                "loop %u us inference %u us overruns %u stall kicks %u%s motor missed %u\n", t.mode,
                t.flags, t.battery_v, t.action, t.motor_velocity_rad_s, t.sense_us, t.loop_us,
                t.inference_us, t.overruns, t.stall_kicks, t.stall_gave_up ? " (gave up)" : "",
                t.motor_missed);
}

void loop() {
  static uint32_t last_said_ms = 0;
  const bool say = millis() - last_said_ms > 2000;
  if (say) last_said_ms = millis();
  if (refusal != nullptr) {
    if (say) Serial.printf("station: refusing to run: %s (station MAC %s)\n", refusal,
                           WiFi.macAddress().c_str());
    delay(100);
    return;
  }

  static bool mode_was_down = false;
  const bool mode_down = digitalRead(PIN_MODE) == LOW;          // stop -> projection -> policy
  if (mode_down && !mode_was_down) mode = (mode == ROCK_MODE_POLICY) ? ROCK_MODE_STOP : mode + 1;
  mode_was_down = mode_down;
  // The deflection is the gait (ROCK_STICK_PRECISE to ROCK_STICK_FULL); released, the stick is sent
  // centred, (0, 0), and the robot holds action 0.
  float stick[2];
  rock_station_stick(axis(PIN_JOY_X), axis(PIN_JOY_Y), stick);
  const uint8_t send_mode = digitalRead(PIN_JUMP) == LOW ? (uint8_t)ROCK_MODE_JUMP : mode;

  portENTER_CRITICAL(&telemetry_lock);
  const RockTelemetry t = telemetry;
  const bool fresh = heard && millis() - heard_ms < TELEMETRY_LOST_MS;
  const bool print = unprinted;
  unprinted = false;
  portEXIT_CRITICAL(&telemetry_lock);

  // The robot obeys only packets carrying the nonce of its telemetry: without one, send nothing.
  if (fresh) {
    uint8_t packet[ROCK_COMMAND_PACKET_BYTES];
    rock_pack_command(send_mode, stick[0], stick[1], t.robot_nonce, sequence++, packet);
    esp_now_send(robot_mac, packet, sizeof(packet));
  } else if (say) {
    Serial.printf("station: waiting for the robot's telemetry (station MAC %s)\n",
                  WiFi.macAddress().c_str());
  }
  if (print) print_telemetry(t);
  delay(20);
}
