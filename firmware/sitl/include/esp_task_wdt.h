// Host stand-in for ESP-IDF 5.x's task watchdog (esp_task_wdt.h): world.cpp panics (reboots) when
// a subscribed task has not reset it for timeout_ms.
#pragma once
#include <esp_system.h>
typedef struct { uint32_t timeout_ms; uint32_t idle_core_mask; bool trigger_panic; }
    esp_task_wdt_config_t;
// fail:esp_task_wdt makes every call return ESP_FAIL and watch nothing.
inline esp_err_t esp_task_wdt_init(const esp_task_wdt_config_t* c) {
  if (world_fails("esp_task_wdt")) return ESP_FAIL;
  world_wdt_configure(c->timeout_ms);
  return ESP_OK;
}
inline esp_err_t esp_task_wdt_reconfigure(const esp_task_wdt_config_t* c) {
  return esp_task_wdt_init(c);
}
inline esp_err_t esp_task_wdt_add(void*) {
  if (world_fails("esp_task_wdt")) return ESP_FAIL;
  world_wdt_add();
  return ESP_OK;
}
inline esp_err_t esp_task_wdt_reset() { world_wdt_feed(); return ESP_OK; }
