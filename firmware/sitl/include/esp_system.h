// Host stand-in for ESP-IDF's esp_system.h: the reset reason (world.cpp keeps it across boots).
#pragma once
#include "../world.h"
typedef enum { ESP_RST_UNKNOWN = 0, ESP_RST_POWERON = 1, ESP_RST_PANIC = 4,
               ESP_RST_TASK_WDT = 6 } esp_reset_reason_t;
inline esp_reset_reason_t esp_reset_reason() {
  const int r = world_reset_reason();
  return r == 2 ? ESP_RST_TASK_WDT : r == 1 ? ESP_RST_PANIC : ESP_RST_POWERON;
}
typedef int esp_err_t;
#define ESP_OK 0
#define ESP_FAIL -1
#define ESP_ERR_INVALID_ARG 0x102    // esp_err.h
