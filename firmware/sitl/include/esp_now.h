// Host stand-in for ESP-IDF 5.x's esp_now.h: the world delivers the station's packets to the
// registered callback (as the WiFi task would, between two of the loop's calls) and takes the
// robot's telemetry. Encryption is not modelled: the world's station is the paired one.
#pragma once
#include <esp_system.h>
typedef struct { uint8_t peer_addr[6]; uint8_t lmk[16]; uint8_t channel; int ifidx;
                 bool encrypt; void* priv; } esp_now_peer_info_t;
typedef struct { uint8_t* src_addr; uint8_t* des_addr; void* rx_ctrl; } esp_now_recv_info_t;
typedef void (*esp_now_recv_cb_t)(const esp_now_recv_info_t*, const uint8_t*, int);
static esp_now_recv_cb_t sitl_recv_cb = nullptr;   // static: each boot's copy its own
inline void sitl_recv_trampoline(const uint8_t* mac, const uint8_t* data, int length) {
  esp_now_recv_info_t info = {const_cast<uint8_t*>(mac), nullptr, nullptr};
  sitl_recv_cb(&info, data, length);
}
inline esp_err_t esp_now_init() { return world_fails("esp_now_init") ? ESP_FAIL : ESP_OK; }
inline esp_err_t esp_now_set_pmk(const uint8_t*) { return ESP_OK; }
inline esp_err_t esp_now_add_peer(const esp_now_peer_info_t*) { return ESP_OK; }
inline esp_err_t esp_now_register_recv_cb(esp_now_recv_cb_t cb) {
  sitl_recv_cb = cb;
  world_radio_register(sitl_recv_trampoline);
  return ESP_OK;
}
#define ESP_ERR_ESPNOW_NO_MEM 0x3067    // ESP_ERR_ESPNOW_BASE + 3: the send queue is full
inline esp_err_t esp_now_send(const uint8_t*, const uint8_t* data, size_t length) {
  if (world_fails("esp_now_send")) return ESP_ERR_ESPNOW_NO_MEM;
  world_radio_send(data, (int)length);
  return ESP_OK;
}
