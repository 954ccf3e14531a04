// Host stand-in for Vertiq's IQ Module Communication 1.8.1: GenericInterface (packets in and out
// as bytes) and the client entries rock.ino uses, with the library's semantics (client_
// communication.hpp): get/set/save queue a packet; a reply marks the entry fresh; get_reply()
// clears it. The packet layout is Vertiq's (world.h, sitl_crc16); the module is in world.cpp.
#pragma once
#include <Arduino.h>

enum Access { kGet = 0, kSet = 1, kSave = 2, kReply = 3 };

class GenericInterface {
 public:
  int8_t SendPacket(uint8_t type, const uint8_t* data, uint8_t length) {
    if (tx_length_ + length + 5 > (int)sizeof(tx_)) return -1;   // a full buffer drops it
    uint8_t* p = tx_ + tx_length_;
    p[0] = 0x55; p[1] = length; p[2] = type;
    memcpy(p + 3, data, length);
    const uint16_t crc = sitl_crc16(p + 1, length + 2);
    p[3 + length] = (uint8_t)(crc & 0xFF);
    p[4 + length] = (uint8_t)(crc >> 8);
    tx_length_ += length + 5;
    return 0;
  }
  int8_t GetTxBytes(uint8_t* out, uint8_t& length) {
    if (tx_length_ == 0) return 0;
    memcpy(out, tx_, tx_length_);
    length = (uint8_t)tx_length_;
    tx_length_ = 0;
    return 1;
  }
  int8_t SetRxBytes(const uint8_t* in, uint16_t length) {
    if (rx_length_ + length > (int)sizeof(rx_)) return -1;
    memcpy(rx_ + rx_length_, in, length);
    rx_length_ += length;
    return 0;
  }
  // The next whole packet (type, payload), skipping bytes that start none.
  int8_t PeekPacket(uint8_t** packet, uint8_t* length) {
    while (rx_length_ > 0) {
      if (rx_[0] != 0x55) { drop(1); continue; }
      if (rx_length_ < 2 || rx_length_ < rx_[1] + 5) return 0;
      const int n = rx_[1];
      const uint16_t crc = sitl_crc16(rx_ + 1, n + 2);
      if (rx_[n + 3] != (crc & 0xFF) || rx_[n + 4] != (crc >> 8)) { drop(1); continue; }
      *packet = rx_ + 2;
      *length = (uint8_t)(n + 1);
      return 1;
    }
    return 0;
  }
  int8_t DropPacket() {
    if (rx_length_ >= 2 && rx_[0] == 0x55) drop(rx_[1] + 5);
    return 0;
  }

 private:
  void drop(int n) { memmove(rx_, rx_ + n, rx_length_ - n); rx_length_ -= n; }
  uint8_t tx_[64], rx_[64];                      // the library's buffers are 64 bytes too
  int tx_length_ = 0, rx_length_ = 0;
};

class ClientEntryVoid {
 public:
  ClientEntryVoid(uint8_t type, uint8_t obj, uint8_t sub) : type_(type), obj_(obj), sub_(sub) {}
  void set(GenericInterface& com) { send(com, kSet); }
  void Reply(const uint8_t*, uint8_t) {}
  const uint8_t type_, obj_, sub_;
 private:
  void send(GenericInterface& com, Access access) {
    const uint8_t message[2] = {sub_, (uint8_t)((obj_ << 2) | access)};
    com.SendPacket(type_, message, 2);
  }
};

template <typename T>
class ClientEntry {
 public:
  ClientEntry(uint8_t type, uint8_t obj, uint8_t sub) : type_(type), obj_(obj), sub_(sub) {}
  void get(GenericInterface& com) { send(com, kGet, nullptr); }
  void set(GenericInterface& com, T value) { send(com, kSet, &value); }
  void save(GenericInterface& com) { send(com, kSave, nullptr); }
  void Reply(const uint8_t* data, uint8_t length) {
    if (length == sizeof(T)) { memcpy(&value_, data, sizeof(T)); is_fresh_ = true; }
  }
  T get_reply() { is_fresh_ = false; return value_; }
  bool IsFresh() { return is_fresh_; }
  const uint8_t type_, obj_, sub_;
 private:
  void send(GenericInterface& com, Access access, const T* value) {
    uint8_t message[2 + sizeof(T)] = {sub_, (uint8_t)((obj_ << 2) | access)};
    if (value) memcpy(message + 2, value, sizeof(T));
    com.SendPacket(type_, message, value ? 2 + sizeof(T) : 2);
  }
  bool is_fresh_ = false;
  T value_ = T();
};

// Reply parsing as ParseMsg does: type, sub, obj in the high six bits, access in the low two.
#define SITL_REPLY_TO(entry)                                          \
  if (sub == entry.sub_ && type == entry.type_ && obj == entry.obj_) \
    entry.Reply(data + 3, length - 3)

class MultiTurnAngleControlClient {
 public:
  explicit MultiTurnAngleControlClient(uint8_t obj)
      : ctrl_coast_(59, obj, 2), timeout_(59, obj, 8), ctrl_volts_(59, obj, 10),
        obs_angular_displacement_(59, obj, 11), obs_angular_velocity_(59, obj, 12) {}
  void ReadMsg(uint8_t* data, uint8_t length) {
    if (length < 3 || (data[2] & 3) != kReply) return;
    const uint8_t type = data[0], sub = data[1], obj = data[2] >> 2;
    SITL_REPLY_TO(timeout_);
    SITL_REPLY_TO(obs_angular_displacement_);
    SITL_REPLY_TO(obs_angular_velocity_);
  }
  ClientEntryVoid ctrl_coast_;
  ClientEntry<float> timeout_, ctrl_volts_, obs_angular_displacement_, obs_angular_velocity_;
};

class PowerMonitorClient {
 public:
  explicit PowerMonitorClient(uint8_t obj) : volts_(69, obj, 0) {}
  void ReadMsg(uint8_t* data, uint8_t length) {
    if (length < 3 || (data[2] & 3) != kReply) return;
    const uint8_t type = data[0], sub = data[1], obj = data[2] >> 2;
    SITL_REPLY_TO(volts_);
  }
  ClientEntry<float> volts_;
};
