# The lrognav graph, in profiles that match the laptop/robot split (deploy/README.md):
#
#   docker compose up                    the `sim` profile (the project's .env): everything on one
#                                        host with the embedded world and the ROS 2 bridge
#   docker compose --profile record up   the same plus an MCAP recorder (runs/recording.mcap)
#   docker compose --profile robot up    on the robot: TLS + ACL router, Kobuki bridge, camera,
#                                        mapper, planner (first: `lrognav certs deploy/certs`)
#   docker compose --profile laptop up   on the laptop: goal predictor, perception and room_clip
#                                        against the robot's router (LROGNAV_ROBOT_ADDR)
#
# Every image is the CPU `runtime` target (the shipped models are small ONNX networks, and every
# service defaults to device=cpu). For an NVIDIA GPU on the laptop add deploy/compose.gpu.yml;
# for a real Kobuki on the robot add deploy/compose.kobuki.yml (its serial device). A service is
# a client of a router; config is environment (see services/*/README.md).
name: lrognav

# One Dockerfile; EXTRAS picks each image's service group. LROGNAV_PYTHON_IMAGE swaps the base
# (any Debian-based Python 3.11+, e.g. a registry mirror's copy of python:3.11-slim).
x-build: &build
  context: .
  dockerfile: deploy/Dockerfile
  target: runtime
x-build-args: &build-args
  PYTHON_IMAGE: ${LROGNAV_PYTHON_IMAGE:-python:3.11-slim}

x-lrognav-service: &lrognav-service
  image: lrognav/runtime:0.1.0
  build:
    <<: *build
    args: { <<: *build-args, EXTRAS: "record" }
  environment: &lrognav-env
    LROGNAV_ZENOH_CONNECT: tcp/zenoh:7447
    LROGNAV_ROBOT: ${LROGNAV_ROBOT:-robot0}
    LROGNAV_LOG_LEVEL: ${LROGNAV_LOG_LEVEL:-INFO}
  depends_on:
    zenoh:
      condition: service_started
  restart: unless-stopped
  # Zenoh shared memory (large RGB-D frames and maps) needs every process that shares it, the
  # routers included, in one IPC namespace, and may lock its 64 MiB pool in memory (Docker's
  # default memlock limit, 8 MiB, refuses it). Drop these lines to send those frames over TCP.
  ipc: host
  ulimits: &memlock
    memlock: -1

# The certificates `lrognav certs deploy/certs` makes (git-ignored: keys are never committed).
# A bind that must exist: without the folder, container creation stops with "bind source path
# does not exist" instead of mounting an empty folder.
x-certs: &certs
  type: bind
  source: ./deploy/certs
  target: /certs
  read_only: true
  bind:
    create_host_path: false

# The robot's services: mutual TLS to the robot's router, each with its own certificate (the
# CN is the identity the access-control list checks; LROGNAV_ZENOH_TLS_IDENTITY names it).
x-robot-service: &robot-service
  <<: *lrognav-service
  profiles: ["robot"]
  depends_on:
    zenoh-robot:
      condition: service_started
  volumes:
    - *certs

x-robot-env: &robot-env
  LROGNAV_ZENOH_CONNECT: tls/zenoh-robot:7447
  LROGNAV_ZENOH_TLS_DIR: /certs
  LROGNAV_ROBOT: ${LROGNAV_ROBOT:-robot0}
  LROGNAV_LOG_LEVEL: ${LROGNAV_LOG_LEVEL:-INFO}

# The laptop's services: no router of their own; they dial the robot's router over TLS
# (LROGNAV_ROBOT_ADDR; its certificate must name that address: `lrognav certs --router-host`).
# No shared memory across hosts, so the network codecs are on.
x-laptop-service: &laptop-service
  <<: *lrognav-service
  profiles: ["laptop"]
  depends_on: {}
  volumes:
    - *certs

x-laptop-env: &laptop-env
  LROGNAV_ZENOH_CONNECT: tls/${LROGNAV_ROBOT_ADDR:-192.168.1.10}:7447
  LROGNAV_ZENOH_TLS_DIR: /certs
  LROGNAV_ZENOH_SHM: "false"
  LROGNAV_ZENOH_CONNECT_TIMEOUT_S: "60"
  LROGNAV_ROBOT: ${LROGNAV_ROBOT:-robot0}
  LROGNAV_LOG_LEVEL: ${LROGNAV_LOG_LEVEL:-INFO}

services:
  # ---- sim: one host (and record: the sim plus a recorder) --------------------------------
  zenoh:
    image: eclipse/zenoh:1.10.2
    profiles: ["sim", "record"]
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    # This router has neither TLS nor access control: reachable from this host only.
    ports:
      - "127.0.0.1:7447:7447"
    ipc: host
    ulimits: *memlock
    restart: unless-stopped

  recorder:
    <<: *lrognav-service
    profiles: ["record"]
    command: ["lrognav-recorder"]
    environment:
      <<: *lrognav-env
      LROGNAV_RECORDER_PATH: /app/runs/recording.mcap
    volumes:
      - ./runs:/app/runs

  sim:
    <<: *lrognav-service
    profiles: ["sim", "record"]
    build:
      <<: *build
      args: { <<: *build-args, EXTRAS: "sim" }
    image: lrognav/sim:0.1.0
    command: ["lrognav-sim"]
    environment:
      <<: *lrognav-env
      LROGNAV_SIM_HOUSE: ${LROGNAV_SIM_HOUSE:-procedural:0}
      LROGNAV_SIM_WIDTH: "160"
      LROGNAV_SIM_HEIGHT: "120"
      MUJOCO_GL: egl

  perception:
    <<: *lrognav-service
    profiles: ["sim", "record"]
    build: &perception-build
      <<: *build
      args: { <<: *build-args, EXTRAS: "perception" }
    image: lrognav/perception:0.1.0
    command: ["lrognav-perception"]

  # The room belief (perception/room). Backend gt (the default) reads the sim's true room on
  # sim/semantic (no scipy or scikit-fmm); trained and clip run ONNX models: the perception
  # image (opencv, onnxruntime) serves all three.
  room_clip:
    <<: *lrognav-service
    profiles: ["sim", "record"]
    build: *perception-build
    image: lrognav/perception:0.1.0
    command: ["lrognav-room-clip"]

  mapper:
    <<: *lrognav-service
    profiles: ["sim", "record"]
    build: &mapper-build
      <<: *build
      args: { <<: *build-args, EXTRAS: "mapper" }
    image: lrognav/mapper:0.1.0
    command: ["lrognav-mapper"]

  goal_predictor:
    <<: *lrognav-service
    profiles: ["sim", "record"]
    build: &goal-predictor-build
      <<: *build
      args: { <<: *build-args, EXTRAS: "predictor" }
    image: lrognav/goal-predictor:0.1.0
    command: ["lrognav-goal-predictor"]
    environment:
      <<: *lrognav-env
      # The shipped tiny LROGNav model, measured better than FBE on the development floors
      # (shared/lrognav/data/models/lrognav-tiny.md); fbe, poni and random stay one variable away.
      LROGNAV_GOAL_PREDICTOR_METHOD: ${LROGNAV_GOAL_PREDICTOR_METHOD:-lrognav}

  planner:
    <<: *lrognav-service
    profiles: ["sim", "record"]
    build: &planner-build
      <<: *build
      args: { <<: *build-args, EXTRAS: "planner" }
    image: lrognav/planner:0.1.0
    command: ["lrognav-planner"]

  # On the plain router only: the robot's access-control list refuses the bridge's rmw_zenoh
  # keys (outside lrognav/) and its /cmd_vel (deploy/README.md, Access control).
  ros2_bridge:
    <<: *lrognav-service
    profiles: ["sim", "record"]
    build:
      <<: *build
      args: { <<: *build-args, EXTRAS: "ros2" }
    image: lrognav/ros2_bridge:0.1.0
    command: ["lrognav-ros2-bridge"]
    environment:
      <<: *lrognav-env
      LROGNAV_ROS2_BRIDGE_DISTRO: ${LROGNAV_ROS2_BRIDGE_DISTRO:-jazzy}
      LROGNAV_ROS2_BRIDGE_DOMAIN_ID: ${ROS_DOMAIN_ID:-0}

  # ---- robot: the base side ----------------------------------------------------------------
  # The robot's router dies on a missing router.key with a TLS error; this one-shot check says
  # which file is missing and how to make it, and the router starts only after it passed.
  robot-certs:
    <<: *robot-service
    depends_on: {}
    restart: "no"
    command:
      - sh
      - -c
      - >-
        for f in ca.crt router.crt router.key kobuki.key camera.key mapper.key planner.key; do
        [ -s /certs/$$f ] || { echo "deploy/certs/$$f is missing: make the certificates with
        lrognav certs deploy/certs --router-host zenoh-robot --router-host <the robot's address>
        (deploy/README.md, Certificates)"; exit 1; }; done

  zenoh-robot:
    image: eclipse/zenoh:1.10.2
    profiles: ["robot"]
    command: ["-c", "/etc/zenoh/router.json5"]
    depends_on:
      robot-certs:
        condition: service_completed_successfully
    volumes:
      - ./deploy/zenoh/router-tls-acl.json5:/etc/zenoh/router.json5:ro
      - <<: *certs
        target: /etc/zenoh/certs
    # Mutual TLS + default-deny access control: this one may face the network.
    ports:
      - "7447:7447"
    ipc: host
    ulimits: *memlock
    restart: unless-stopped

  # The serial device is mapped by deploy/compose.kobuki.yml (LROGNAV_KOBUKI_DEVICE_HOST), so
  # LROGNAV_KOBUKI_DEVICE=virtual (the built-in emulator) runs on a host without one.
  kobuki:
    <<: *robot-service
    build:
      <<: *build
      args: { <<: *build-args, EXTRAS: "kobuki" }
    image: lrognav/kobuki:0.1.0
    command: ["lrognav-kobuki"]
    environment:
      <<: *robot-env
      LROGNAV_ZENOH_TLS_IDENTITY: kobuki
      LROGNAV_KOBUKI_DEVICE: ${LROGNAV_KOBUKI_DEVICE:-/dev/kobuki}
      LROGNAV_KOBUKI_CMD_TIMEOUT_MS: "500"

  # The camera (services/camera/README.md): the virtual world at the base's odometry pose, or
  # LROGNAV_CAMERA_SOURCE=opencv for RGB from a device with rendered depth. It also serves the
  # episode (sim/reset, task/goal, episode/status) as the sim would.
  camera:
    <<: *robot-service
    build:
      <<: *build
      args: { <<: *build-args, EXTRAS: "sim" }
    image: lrognav/sim:0.1.0
    command: ["lrognav-camera"]
    environment:
      <<: *robot-env
      LROGNAV_ZENOH_TLS_IDENTITY: camera
      LROGNAV_CAMERA_SOURCE: ${LROGNAV_CAMERA_SOURCE:-virtual}
      LROGNAV_CAMERA_HOUSE: ${LROGNAV_CAMERA_HOUSE:-procedural:0}
      LROGNAV_CAMERA_WIDTH: "160"
      LROGNAV_CAMERA_HEIGHT: "120"
      MUJOCO_GL: egl

  robot-mapper:
    <<: *robot-service
    build: *mapper-build
    image: lrognav/mapper:0.1.0
    command: ["lrognav-mapper"]
    environment:
      <<: *robot-env
      LROGNAV_ZENOH_TLS_IDENTITY: mapper
      LROGNAV_MAPPER_LOCKSTEP: "false"

  robot-planner:
    <<: *robot-service
    build: *planner-build
    image: lrognav/planner:0.1.0
    command: ["lrognav-planner"]
    environment:
      <<: *robot-env
      LROGNAV_ZENOH_TLS_IDENTITY: planner
      LROGNAV_PLANNER_COMMAND_MODE: velocity

  # ---- laptop: the goal side ---------------------------------------------------------------
  laptop-goal-predictor:
    <<: *laptop-service
    build: *goal-predictor-build
    image: lrognav/goal-predictor:0.1.0
    command: ["lrognav-goal-predictor"]
    environment:
      <<: *laptop-env
      LROGNAV_ZENOH_TLS_IDENTITY: goal_predictor
      LROGNAV_GOAL_PREDICTOR_METHOD: ${LROGNAV_GOAL_PREDICTOR_METHOD:-lrognav}
      # Off the sim no room belief comes per frame: decide with the latest one.
      LROGNAV_GOAL_PREDICTOR_LOCKSTEP: "false"

  laptop-perception:
    <<: *laptop-service
    build: *perception-build
    image: lrognav/perception:0.1.0
    command: ["lrognav-perception"]
    environment:
      <<: *laptop-env
      LROGNAV_ZENOH_TLS_IDENTITY: perception

  # The room belief (services/room_clip). Off the sim nothing is lock-step: a belief of the
  # newest frame at rate_hz. Backend gt reads the camera's sim/semantic, which carries no true
  # room (truth_room -1), so its beliefs are empty until a room classifier backend exists.
  laptop-room-clip:
    <<: *laptop-service
    build: *perception-build
    image: lrognav/perception:0.1.0
    command: ["lrognav-room-clip"]
    environment:
      <<: *laptop-env
      LROGNAV_ZENOH_TLS_IDENTITY: room_clip
      LROGNAV_ROOM_CLIP_LOCKSTEP: "false"
