# The lrognav graph, in three profiles that match the laptop/robot split (deploy/README.md):
#
#   docker compose --profile sim up      everything on one host with the embedded world
#   docker compose --profile robot up    on the robot: TLS + ACL router, Kobuki bridge, camera,
#                                        mapper, planner (certificates: `lrognav certs deploy/certs`)
#   docker compose --profile laptop up   on the laptop: goal predictor, perception and room_clip in
#                                        the GPU image, against the robot's router (LROGNAV_ROBOT_ADDR)
#
# `--profile gpu` is the laptop's GPU services alone (the same entries); `--profile record` adds
# an MCAP recorder to the sim. A plain `docker compose up` starts nothing: pick a profile.
# Every service is a client of a router; config is environment (see services/*/README.md).
name: lrognav

x-lrognav-service: &lrognav-service
  image: lrognav/runtime:0.1.0
  build:
    context: .
    dockerfile: deploy/Dockerfile
    target: runtime
    args:
      EXTRAS: "record"
  environment: &lrognav-env
    LROGNAV_ZENOH_CONNECT: tcp/zenoh:7447
    LROGNAV_ROBOT: ${LROGNAV_ROBOT:-robot0}
    LROGNAV_LOG_LEVEL: ${LROGNAV_LOG_LEVEL:-INFO}
  depends_on:
    zenoh:
      condition: service_started
  restart: unless-stopped
  # Zenoh shared memory between containers on one host (large RGB-D frames and maps) needs
  # one IPC namespace; drop this line to fall back to sending those frames over TCP.
  ipc: host

# The robot's services: mutual TLS to the robot's router, each with its own certificate (the
# CN is the identity the access-control list checks; LROGNAV_ZENOH_TLS_IDENTITY names it).
x-robot-service: &robot-service
  <<: *lrognav-service
  profiles: ["robot"]
  depends_on:
    zenoh-robot:
      condition: service_started
  volumes:
    - ./deploy/certs:/certs:ro

x-robot-env: &robot-env
  LROGNAV_ZENOH_CONNECT: tls/zenoh-robot:7447
  LROGNAV_ZENOH_TLS_DIR: /certs
  LROGNAV_ROBOT: ${LROGNAV_ROBOT:-robot0}
  LROGNAV_LOG_LEVEL: ${LROGNAV_LOG_LEVEL:-INFO}

# The laptop's services: the GPU image, no router of their own; they dial the robot's router
# over TLS (LROGNAV_ROBOT_ADDR; its certificate must name that address: `lrognav certs
# --router-host`). No shared memory across hosts, so the network codecs are on.
x-laptop-service: &laptop-service
  image: lrognav/gpu:0.1.0
  build:
    context: .
    dockerfile: deploy/Dockerfile
    target: gpu
    args:
      EXTRAS: "predictor,perception"
  profiles: ["laptop", "gpu"]
  restart: unless-stopped
  volumes:
    - ./deploy/certs:/certs:ro
  deploy:
    resources:
      reservations:
        devices:
          - driver: nvidia
            count: all
            capabilities: [gpu]

x-laptop-env: &laptop-env
  LROGNAV_ZENOH_CONNECT: tls/${LROGNAV_ROBOT_ADDR:-192.168.1.10}:7447
  LROGNAV_ZENOH_TLS_DIR: /certs
  LROGNAV_ZENOH_SHM: "false"
  LROGNAV_ZENOH_CONNECT_TIMEOUT_S: "60"
  LROGNAV_ROBOT: ${LROGNAV_ROBOT:-robot0}
  LROGNAV_LOG_LEVEL: ${LROGNAV_LOG_LEVEL:-INFO}
  NVIDIA_VISIBLE_DEVICES: all

services:
  # ---- sim: one host -----------------------------------------------------------------------
  zenoh:
    image: eclipse/zenoh:1.10.2
    profiles: ["sim", "record"]
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    # This router has neither TLS nor access control: reachable from this host only.
    ports:
      - "127.0.0.1:7447:7447"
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
    profiles: ["sim"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "sim"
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
    profiles: ["sim"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "perception"
    image: lrognav/perception:0.1.0
    command: ["lrognav-perception"]

  # The room belief (perception/room) for a goal method that reads it; backend gt reads the
  # sim's true room on sim/semantic (lrognav.learning: the planner extras' scikit-fmm and scipy).
  room_clip:
    <<: *lrognav-service
    profiles: ["sim"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "planner"
    image: lrognav/room-clip:0.1.0
    command: ["lrognav-room-clip"]

  mapper:
    <<: *lrognav-service
    profiles: ["sim"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "mapper"
    image: lrognav/mapper:0.1.0
    command: ["lrognav-mapper"]

  goal_predictor:
    <<: *lrognav-service
    profiles: ["sim"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "predictor"
    image: lrognav/goal-predictor:0.1.0
    command: ["lrognav-goal-predictor"]
    environment:
      <<: *lrognav-env
      # The shipped tiny LROGNav model, measured better than FBE on the development floors
      # (shared/lrognav/data/models/lrognav-tiny.md); fbe, poni and random stay one variable away.
      LROGNAV_GOAL_PREDICTOR_METHOD: ${LROGNAV_GOAL_PREDICTOR_METHOD:-lrognav}

  planner:
    <<: *lrognav-service
    profiles: ["sim"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "planner"
    image: lrognav/planner:0.1.0
    command: ["lrognav-planner"]

  ros2_bridge:
    <<: *lrognav-service
    profiles: ["sim"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "ros2"
    image: lrognav/ros2_bridge:0.1.0
    command: ["lrognav-ros2-bridge"]
    environment:
      <<: *lrognav-env
      LROGNAV_ROS2_BRIDGE_DISTRO: ${LROGNAV_ROS2_BRIDGE_DISTRO:-jazzy}
      LROGNAV_ROS2_BRIDGE_DOMAIN_ID: ${ROS_DOMAIN_ID:-0}

  # ---- robot: the base side ----------------------------------------------------------------
  zenoh-robot:
    image: eclipse/zenoh:1.10.2
    profiles: ["robot"]
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router-tls-acl.json5:/etc/zenoh/router.json5:ro
      - ./deploy/certs:/etc/zenoh/certs:ro
    # Mutual TLS + default-deny access control: this one may face the network.
    ports:
      - "7447:7447"
    restart: unless-stopped

  kobuki:
    <<: *robot-service
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "kobuki"
    image: lrognav/kobuki:0.1.0
    command: ["lrognav-kobuki"]
    environment:
      <<: *robot-env
      LROGNAV_ZENOH_TLS_IDENTITY: kobuki
      LROGNAV_KOBUKI_DEVICE: ${LROGNAV_KOBUKI_DEVICE:-/dev/kobuki}
      LROGNAV_KOBUKI_CMD_TIMEOUT_MS: "500"
    devices:
      - ${LROGNAV_KOBUKI_DEVICE_HOST:-/dev/kobuki}:/dev/kobuki

  # The camera (services/camera/README.md): the virtual world at the base's odometry pose, or
  # LROGNAV_CAMERA_SOURCE=opencv for RGB from a device with rendered depth. It also serves the
  # episode (sim/reset, task/goal, episode/status) as the sim would.
  camera:
    <<: *robot-service
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "sim"
    image: lrognav/camera:0.1.0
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
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "mapper"
    image: lrognav/mapper:0.1.0
    command: ["lrognav-mapper"]
    environment:
      <<: *robot-env
      LROGNAV_ZENOH_TLS_IDENTITY: mapper
      LROGNAV_MAPPER_LOCKSTEP: "false"

  robot-planner:
    <<: *robot-service
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "planner"
    image: lrognav/planner:0.1.0
    command: ["lrognav-planner"]
    environment:
      <<: *robot-env
      LROGNAV_ZENOH_TLS_IDENTITY: planner
      LROGNAV_PLANNER_COMMAND_MODE: velocity

  # ---- laptop: the GPU side ----------------------------------------------------------------
  laptop-goal-predictor:
    <<: *laptop-service
    command: ["lrognav-goal-predictor"]
    environment:
      <<: *laptop-env
      LROGNAV_ZENOH_TLS_IDENTITY: goal_predictor
      LROGNAV_GOAL_PREDICTOR_METHOD: ${LROGNAV_GOAL_PREDICTOR_METHOD:-lrognav}
      # Off the sim no room belief comes per frame: decide with the latest one.
      LROGNAV_GOAL_PREDICTOR_LOCKSTEP: "false"

  laptop-perception:
    <<: *laptop-service
    command: ["lrognav-perception"]
    environment:
      <<: *laptop-env
      LROGNAV_ZENOH_TLS_IDENTITY: perception

  # The room belief (services/room_clip). Off the sim nothing is lock-step: a belief of the
  # newest frame at rate_hz. Backend gt reads the camera's sim/semantic, which carries no true
  # room (truth_room -1), so its beliefs are empty until a room classifier backend exists.
  laptop-room-clip:
    <<: *laptop-service
    command: ["lrognav-room-clip"]
    environment:
      <<: *laptop-env
      LROGNAV_ZENOH_TLS_IDENTITY: room_clip
      LROGNAV_ROOM_CLIP_LOCKSTEP: "false"
