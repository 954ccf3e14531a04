// Host stand-in for arduino-esp32's WiFi.h: the station mode and the MAC, nothing else.
#pragma once
#include <Arduino.h>
#define WIFI_STA 1
class WiFiClass {
 public:
  bool mode(int) { return !world_fails("WiFi.mode"); }   // false: esp_wifi_init/set_mode failed
  String macAddress() { return String("24:6F:28:00:00:02"); }
};
static WiFiClass WiFi;
