#!/usr/bin/env bash
# Builds (and with PORT set, flashes) the robot's firmware in policy and projection mode, and the
# station, with the Arduino CLI and a pinned board package: its prebuilt esp-tflite-micro runs the
# shipped per-tensor int8 model with ESP-NN (README, Libraries). Needs arduino-cli and the
# internet; the project's own machines have neither, so there the host compile and the firmware in
# the loop (firmware/sitl) are the checks, and this script was not run.
#
#     firmware/build.sh                       # compile both sketches into build/
#     PORT=/dev/ttyACM0 firmware/build.sh     # and flash the robot
set -euo pipefail
cd "$(dirname "$0")"
CORE="esp32:esp32@3.3.5"
FQBN="esp32:esp32:XIAO_ESP32S3"
LIBS=("Adafruit BNO08x@1.2.5" "Adafruit BusIO@1.17.4" "Adafruit Unified Sensor@1.1.15"
      "IQ Module Communication@1.8.1")

arduino-cli core update-index
arduino-cli core install "$CORE"
arduino-cli lib install "${LIBS[@]}"

# What the board package bundles, read from its library build's versions.txt, never assumed:
# esp-tflite-micro 1.2.0 (the 3.0 line) fails to build under ARDUINO (flatbuffers' <utility.h>);
# a per-channel model would need 1.3.4 or newer, the shipped per-tensor one runs on any 1.3.x.
DATA="$(arduino-cli config get directories.data)"
VERSIONS="$(ls -d "$DATA"/packages/esp32/tools/esp32-arduino-libs/*/ | tail -1)versions.txt"
TFLM="$(grep -Eo 'esp-tflite-micro[^0-9]*[0-9]+\.[0-9]+\.[0-9]+' "$VERSIONS" | grep -Eo '[0-9.]+$')"
echo "board package $CORE bundles esp-tflite-micro $TFLM ($VERSIONS)"
if [ "$(printf '%s\n1.3.0\n' "$TFLM" | sort -V | head -1)" != "1.3.0" ]; then
  echo "esp-tflite-micro $TFLM is older than 1.3.0: it does not build under Arduino" >&2
  exit 1
fi

# USB CDC On Boot: Serial is the USB port, not UART0 on the motor's pins (README, Build and flash)
OPTIONS="CDCOnBoot=cdc"
arduino-cli board details -b "$FQBN:$OPTIONS" > /dev/null      # fails on an unknown option
arduino-cli compile --fqbn "$FQBN:$OPTIONS" --libraries libraries --output-dir ../build/rock rock
arduino-cli compile --fqbn "$FQBN" --libraries libraries --output-dir ../build/station station
if [ -n "${PORT:-}" ]; then
  arduino-cli upload --fqbn "$FQBN:$OPTIONS" -p "$PORT" --input-dir ../build/rock rock
fi
