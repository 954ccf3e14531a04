// station.ino: ROCK's handheld station, a second ESP32 with a 2-axis joystick and two buttons.
// Sends the commanded direction and mode over ESP-NOW at 50 Hz (the robot stops after 300 ms without a valid
// packet) and prints the robot's telemetry on USB serial. The packet format is rock_core.h's, shared with the robot.
#include <Arduino.h>
#include <WiFi.h>
#include <esp_now.h>

#include <rock_core.h>

// Set to the robot's MAC (printed by the robot at boot); the robot's rock_config.h holds this station's MAC.
static const uint8_t ROBOT_MAC[6] = {0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF};
static const int PIN_JOY_X = A0, PIN_JOY_Y = A1;        // joystick: up = +y (the IMU's north), right = +x
static const int PIN_MODE = D2, PIN_JUMP = D3;          // buttons to ground (internal pull-ups)
static const float DEAD_ZONE = 0.15f;

static uint8_t mode = ROCK_MODE_STOP;
static uint8_t sequence = 0;
static float direction[2] = {0.0f, 1.0f};

static void on_receive(const esp_now_recv_info_t* info, const uint8_t* data, int length) {
  if (memcmp(info->src_addr, ROBOT_MAC, 6) != 0 || length != (int)sizeof(RockTelemetry)) return;
  RockTelemetry t;
  memcpy(&t, data, sizeof(t));
  if (t.magic[0] != 'T' || t.magic[1] != 'K') return;
  Serial.printf("mode %u flags 0x%02x battery %.2f V action %+.3f motor %+.1f rad/s loop %u us inference %u us\n",
                t.mode, t.flags, t.battery_v, t.action, t.motor_velocity_rad_s, t.loop_us, t.inference_us);
}

static float axis(int pin) { return (analogRead(pin) - 2048) / 2048.0f; }

void setup() {
  Serial.begin(115200);
  pinMode(PIN_MODE, INPUT_PULLUP);
  pinMode(PIN_JUMP, INPUT_PULLUP);
  WiFi.mode(WIFI_STA);
  Serial.printf("station MAC %s (put it in deploy.py's station_mac)\n", WiFi.macAddress().c_str());
  if (esp_now_init() != ESP_OK) Serial.println("station: ESP-NOW init failed");
  esp_now_register_recv_cb(on_receive);
  esp_now_peer_info_t peer = {};
  memcpy(peer.peer_addr, ROBOT_MAC, 6);
  esp_now_add_peer(&peer);
}

void loop() {
  static bool mode_was_down = false;
  const bool mode_down = digitalRead(PIN_MODE) == LOW;
  if (mode_down && !mode_was_down) mode = (mode == ROCK_MODE_POLICY) ? ROCK_MODE_STOP : mode + 1;  // stop -> proj -> policy
  mode_was_down = mode_down;
  const float x = axis(PIN_JOY_X), y = axis(PIN_JOY_Y);
  if (sqrtf(x * x + y * y) > DEAD_ZONE) { direction[0] = x; direction[1] = y; }   // keep the last direction
  const uint8_t send_mode = digitalRead(PIN_JUMP) == LOW ? (uint8_t)ROCK_MODE_JUMP : mode;
  uint8_t packet[ROCK_COMMAND_PACKET_BYTES];
  rock_pack_command(send_mode, direction[0], direction[1], sequence++, packet);
  esp_now_send(ROBOT_MAC, packet, sizeof(packet));
  delay(20);
}
