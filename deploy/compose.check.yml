# deploy/compose_check.sh's overlay: the same services on one host with no image registry and
# no container network. Every container uses the host's network (all traffic on 127.0.0.1, on
# LROGNAV_CHECK_PORT); builds use the host's network too, with LROGNAV_CHECK_PIP_CA (a CA
# bundle, or an empty file) as pip's certificate bundle. The routers are `lrognav up` hosting
# the very router configs the eclipse/zenoh image would load (mutual TLS and the access-control
# list included), in the lrognav runtime image: eclipse/zenoh cannot be pulled here.
# Not for users: use docker-compose.yml (and deploy/compose.gpu.yml, deploy/compose.kobuki.yml).
x-build: &build
  network: host
  secrets: [pip_ca]

# This machine's engine may not raise the memlock limit ("error setting rlimit type 8:
# operation not permitted"), so the check keeps the default: Zenoh then sends large frames over
# TCP and each service logs "shared memory unavailable" once.
x-host: &host
  network_mode: host
  restart: "no"
  build: *build

x-plain: &plain
  <<: *host
  environment:
    LROGNAV_ZENOH_CONNECT: tcp/127.0.0.1:${LROGNAV_CHECK_PORT:?}

x-tls: &tls
  <<: *host
  environment:
    LROGNAV_ZENOH_CONNECT: tls/127.0.0.1:${LROGNAV_CHECK_PORT:?}

services:
  zenoh:
    network_mode: host
    restart: "no"
    ulimits: !reset {}
    image: lrognav/runtime:0.1.0
    command: ["lrognav", "up", "--listen", "tcp/127.0.0.1:${LROGNAV_CHECK_PORT:?}"]
    environment:
      LROGNAV_ZENOH_CONFIG: /etc/zenoh/router.json5
    ports: !reset []
  zenoh-robot:
    network_mode: host
    restart: "no"
    ulimits: !reset {}
    image: lrognav/runtime:0.1.0
    command: ["lrognav", "up", "--listen", "tls/127.0.0.1:${LROGNAV_CHECK_PORT:?}"]
    environment:
      LROGNAV_ZENOH_CONFIG: /etc/zenoh/router.json5
    ports: !reset []
  recorder:
    <<: *plain
    ulimits: !reset {}
  sim:
    <<: *plain
    ulimits: !reset {}
    environment:
      LROGNAV_ZENOH_CONNECT: tcp/127.0.0.1:${LROGNAV_CHECK_PORT:?}
      LROGNAV_SIM_MAX_STEPS: ${LROGNAV_CHECK_MAX_STEPS:-100}
  perception:
    <<: *plain
    ulimits: !reset {}
  room_clip:
    <<: *plain
    ulimits: !reset {}
  mapper:
    <<: *plain
    ulimits: !reset {}
  goal_predictor:
    <<: *plain
    ulimits: !reset {}
  planner:
    <<: *plain
    ulimits: !reset {}
  ros2_bridge:
    <<: *plain
    ulimits: !reset {}
  robot-certs:
    <<: *host
    ulimits: !reset {}
  kobuki:
    <<: *tls
    ulimits: !reset {}
  camera:
    <<: *tls
    ulimits: !reset {}
  robot-mapper:
    <<: *tls
    ulimits: !reset {}
  robot-planner:
    <<: *tls
    ulimits: !reset {}
  laptop-goal-predictor:
    <<: *tls
    ulimits: !reset {}
  laptop-perception:
    <<: *tls
    ulimits: !reset {}
  laptop-room-clip:
    <<: *tls
    ulimits: !reset {}

secrets:
  pip_ca:
    file: ${LROGNAV_CHECK_PIP_CA:?}
