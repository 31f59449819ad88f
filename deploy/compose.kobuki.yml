# A real Kobuki on the robot: its serial device mapped into the kobuki container.
#   LROGNAV_KOBUKI_DEVICE_HOST=/dev/kobuki \
#     docker compose -f docker-compose.yml -f deploy/compose.kobuki.yml --profile robot up -d
# The base file maps no device, so a host without one (LROGNAV_KOBUKI_DEVICE=virtual) can
# create the container; here a missing variable stops compose with the message below.
services:
  kobuki:
    devices:
      - "${LROGNAV_KOBUKI_DEVICE_HOST:?set LROGNAV_KOBUKI_DEVICE_HOST to the base's serial device, e.g. /dev/kobuki or /dev/ttyUSB0}:/dev/kobuki"
    environment:
      LROGNAV_KOBUKI_DEVICE: /dev/kobuki
