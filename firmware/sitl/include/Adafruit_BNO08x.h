// Host stand-in for Adafruit BNO08x 1.2.5 over I2C, with the traps of its sources kept (read in
// Adafruit_BNO08x.cpp, sh2.c and shtp.c of that release):
//  - begin_I2C returns false before sh2_open when the address does not answer; the transport handle
//    stays NULL and the next sh2_service dereferences it (here: a panic, as on the chip);
//  - every report is decoded into the one sh2_SensorValue_t last given to getSensorEvent; before
//    the first call that pointer is NULL, and a report decoded then writes through it (a panic);
//  - enableReport sends its request at once, but shtp_send retries a NACKed write, servicing the
//    transport between tries, for as long as the sensor NACKs (the loop blocks; a report read
//    between tries is decoded through that pointer);
//  - over I2C the gyro-integrated rotation vector has no timestamp: getSensorEvent says "new"
//    whenever the value's id is that report's;
//  - the sensor's reset (at begin_I2C, or by itself) is reported once through wasReset;
//  - begin_I2C's product-ID exchange (sh2_getProdIds: getProdIdOp has no timeout_us, and opProcess
//    loops until the op completes, sh2.c 478-507 and 747-750) never returns if its reply is lost.
#pragma once
#include <Arduino.h>
#include <Wire.h>

#define BNO08x_I2CADDR_DEFAULT 0x4A
#define SH2_GYRO_INTEGRATED_RV 0x2A
typedef uint8_t sh2_SensorId_t;
typedef struct { float i, j, k, real, angVelX, angVelY, angVelZ; } sh2_GyroIntegratedRV_t;
typedef struct {
  uint8_t sensorId, sequence, status;
  uint64_t timestamp;
  uint32_t delay;
  union { sh2_GyroIntegratedRV_t gyroIntegratedRV; } un;
} sh2_SensorValue_t;

class Adafruit_BNO08x {
 public:
  explicit Adafruit_BNO08x(int8_t reset_pin = -1) { (void)reset_pin; }

  bool begin_I2C(uint8_t address = BNO08x_I2CADDR_DEFAULT, TwoWire* wire = &Wire,
                 int32_t sensor_id = 0) {
    (void)address; (void)wire; (void)sensor_id;
    if (world_i2c_transfer(Wire.getTimeOut()) != 0) {   // i2c_dev->begin() fails: no sh2_open
      Serial.println("I2C address not found");
      return false;
    }
    world_cost(SITL_COST_imu_begin);             // i2chal_open's soft reset, delay(300), advert
    if (world_imu_take_prodid_loss())
      for (;;) world_spend_us(1000);             // opProcess, waiting for the lost reply
    world_imu_begun();
    shtp_open_ = true;
    reset_occurred_ = world_imu_take_reset();    // the reset's advert arrives during sh2_open
    return true;
  }

  bool wasReset() {
    const bool was = reset_occurred_;
    reset_occurred_ = false;
    return was;
  }

  bool getSensorEvent(sh2_SensorValue_t* value) {
    sensor_value_ = value;
    value->timestamp = 0;
    service();
    return !(value->timestamp == 0 && value->sensorId != SH2_GYRO_INTEGRATED_RV);
  }

  bool enableReport(sh2_SensorId_t sensor_id, uint32_t interval_us = 10000) {
    (void)sensor_id;
    if (!shtp_open_) world_panic("LoadProhibited: sh2_setSensorConfig on an unopened transport");
    // setSensorConfigStart sends the request and completes the op at once; shtp_send retries a
    // NACKed write, servicing the transport between tries, for as long as the sensor NACKs.
    world_imu_enable_starts();
    while (world_imu_nacking() || world_i2c_stuck()) service();   // i2chal_write 0: again
    world_cost(SITL_COST_i2c_probe);             // the request's write
    world_imu_enable(interval_us);
    return true;
  }

 private:
  // sh2_service: one SHTP transfer, decoded into sensor_value_ by sensorHandler.
  void service() {
    if (!shtp_open_) world_panic("LoadProhibited: sh2_service -> shtp_service(NULL): begin_I2C "
                                 "had failed, the transport was never opened");
    world_imu_read_hook();
    if (world_i2c_stuck()) { world_i2c_transfer(Wire.getTimeOut()); return; }  // header: timeout
    if (world_imu_nacking()) { world_cost(SITL_COST_imu_poll); return; }   // the read fails
    if (world_imu_take_reset()) reset_occurred_ = true;
    if (!world_imu_pending()) { world_cost(SITL_COST_imu_poll); return; }
    world_cost(SITL_COST_imu_report);
    float quat[4], gyro[3];
    world_imu_pop(quat, gyro);
    if (sensor_value_ == nullptr)
      world_panic("StoreProhibited: sensorHandler decoded a report into _sensor_value = NULL");
    sensor_value_->sensorId = SH2_GYRO_INTEGRATED_RV;
    sensor_value_->timestamp = 0;
    sh2_GyroIntegratedRV_t& r = sensor_value_->un.gyroIntegratedRV;
    r.real = quat[0]; r.i = quat[1]; r.j = quat[2]; r.k = quat[3];
    r.angVelX = gyro[0]; r.angVelY = gyro[1]; r.angVelZ = gyro[2];
  }
  bool shtp_open_ = false, reset_occurred_ = false;
  sh2_SensorValue_t* sensor_value_ = nullptr;
};
