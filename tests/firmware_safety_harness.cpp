// Host harness for tests/test_firmware_safety.py: plays rock_core.h's safety rules along a timeline
// read from stdin, one command a line, one answer a line.
//   consts                                  -> the constants the rules are reasoned with
//   link_start NONCE                        -> the link's nonce
//   packet NOW_MS HEX                       -> parsed accepted (the radio callback's two checks)
//   pack MODE SX SY NONCE SEQ               -> the packet's hex (SX, SY: the stick)
//   link NOW_MS RANDOM                      -> alive renewed nonce (the step's link check)
//   battery_init / battery NOW_MS OK VOLTS  -> filtered_v low known
//   imu NOW_MS / motor NOW_MS               -> (a report arrived; no answer)
//   policy READY                            -> (the model's state; no answer)
//   step NOW_MS COMMANDED ANGLE VELOCITY    -> mode flags jump_phase jump_volts jump_coast
//   schedule NOW_US                         -> due, then if due: late_us next_us overruns
//   mac HEX / key HEX                       -> unicast / placeholder (1 or 0)
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#include "rock_core.h"

static int parse_hex(const char* hex, uint8_t* bytes, int capacity) {
  int length = 0;
  if (strcmp(hex, "-") == 0) return 0;
  for (int i = 0; hex[i] && hex[i + 1] && length < capacity; i += 2)
    bytes[length++] = (uint8_t)strtol(std::string(hex + i, 2).c_str(), 0, 16);
  return length;
}

int main() {
  char op[32];
  RockLink link;
  rock_link_start(&link, 1);
  RockBattery battery;
  rock_battery_init(&battery);
  RockFreshness imu = {false, 0}, motor = {false, 0};
  RockJump jump = {ROCK_JUMP_IDLE, 0};
  RockSchedule schedule = {false, 0, 0};
  bool policy_ready = true;
  while (scanf("%31s", op) == 1) {
    const std::string o = op;
    if (o == "consts") {
      printf("%d %d %d %d %.9g %.9g %.9g %d %d %d %.9g %d %d %d\n", ROCK_RADIO_TIMEOUT_MS,
             ROCK_LINK_LOST_MS, ROCK_IMU_STALE_MS, ROCK_MOTOR_STALE_MS, ROCK_BATTERY_CUTOFF_V,
             ROCK_BATTERY_RESUME_V, ROCK_BATTERY_FILTER_S, ROCK_BATTERY_STALE_MS,
             ROCK_CONTROL_PERIOD_US, ROCK_SCHEDULE_SLACK_US, ROCK_MOTOR_TIMEOUT_S,
             ROCK_IMU_PERIOD_US, (int)sizeof(RockTelemetry), ROCK_COMMAND_PACKET_BYTES);
    } else if (o == "link_start") {
      unsigned nonce;
      if (scanf("%u", &nonce) != 1) return 2;
      rock_link_start(&link, nonce);
      printf("%u\n", link.nonce);
    } else if (o == "packet") {
      unsigned now_ms;
      char hex[256];
      if (scanf("%u %255s", &now_ms, hex) != 2) return 2;
      uint8_t bytes[128];
      const int length = parse_hex(hex, bytes, sizeof(bytes));
      RockCommand command;
      const bool parsed = rock_parse_command(bytes, length, &command);
      const bool accepted = parsed && rock_link_accept(&link, &command, now_ms);
      printf("%d %d\n", parsed ? 1 : 0, accepted ? 1 : 0);
    } else if (o == "pack") {
      unsigned mode, nonce, sequence;
      float sx, sy;
      if (scanf("%u %f %f %u %u", &mode, &sx, &sy, &nonce, &sequence) != 5) return 2;
      uint8_t packet[ROCK_COMMAND_PACKET_BYTES];
      rock_pack_command((uint8_t)mode, sx, sy, nonce, sequence, packet);
      for (int i = 0; i < ROCK_COMMAND_PACKET_BYTES; ++i) printf("%02x", packet[i]);
      printf("\n");
    } else if (o == "link") {
      unsigned now_ms, random_nonce;
      if (scanf("%u %u", &now_ms, &random_nonce) != 2) return 2;
      const bool renewed = rock_link_renew_if_lost(&link, now_ms, random_nonce);
      printf("%d %d %u\n", rock_link_alive(&link, now_ms) ? 1 : 0, renewed ? 1 : 0, link.nonce);
    } else if (o == "battery_init") {
      rock_battery_init(&battery);
    } else if (o == "battery") {
      unsigned now_ms;
      int ok;
      float volts;
      if (scanf("%u %d %f", &now_ms, &ok, &volts) != 3) return 2;
      rock_battery_update(&battery, ok != 0, volts, now_ms);
      printf("%.9g %d %d\n", battery.filtered_v, battery.low ? 1 : 0,
             rock_battery_known(&battery, now_ms) ? 1 : 0);
    } else if (o == "imu" || o == "motor") {
      unsigned now_ms;
      if (scanf("%u", &now_ms) != 1) return 2;
      rock_fresh_mark(o == "imu" ? &imu : &motor, now_ms);
    } else if (o == "policy") {
      int ready;
      if (scanf("%d", &ready) != 1) return 2;
      policy_ready = ready != 0;
    } else if (o == "step") {
      unsigned now_ms, commanded;
      float angle, velocity;
      if (scanf("%u %u %f %f", &now_ms, &commanded, &angle, &velocity) != 4) return 2;
      const RockInputs inputs = {(uint8_t)commanded, rock_link_alive(&link, now_ms),
                                 rock_is_fresh(&imu, now_ms, ROCK_IMU_STALE_MS),
                                 rock_is_fresh(&motor, now_ms, ROCK_MOTOR_STALE_MS), policy_ready};
      const RockDecision d = rock_decide(&inputs, &battery, &jump, angle, velocity, now_ms);
      printf("%u %u %u %.9g %d\n", d.mode, d.flags, jump.phase, d.jump_volts, d.jump_coast ? 1 : 0);
    } else if (o == "schedule") {
      unsigned now_us;
      if (scanf("%u", &now_us) != 1) return 2;
      if (!rock_schedule_due(&schedule, now_us)) {
        printf("0\n");
      } else {
        const uint32_t late_us = rock_schedule_step(&schedule, now_us);
        printf("1 %u %u %u\n", late_us, schedule.next_us, schedule.overruns);
      }
    } else if (o == "mac" || o == "key") {
      char hex[64];
      if (scanf("%63s", hex) != 1) return 2;
      uint8_t bytes[32] = {0};
      parse_hex(hex, bytes, sizeof(bytes));
      const bool yes = o == "mac" ? rock_mac_is_unicast(bytes) : rock_key_is_placeholder(bytes);
      printf("%d\n", yes ? 1 : 0);
    } else {
      return 3;
    }
    fflush(stdout);
  }
  return 0;
}
