# The lrognav graph. `docker compose up` starts the router and the services of the default
# profile; `--profile sim`, `--profile robot`, `--profile gpu` add the others as they exist.
# Every service is a client of the router; config is environment (see services/*/README.md).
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

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "7447:7447"
    restart: unless-stopped

  recorder:
    <<: *lrognav-service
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
    profiles: ["sim", "robot"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "perception"
    image: lrognav/perception:0.1.0
    command: ["lrognav-perception"]

  mapper:
    <<: *lrognav-service
    profiles: ["sim", "robot"]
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
    profiles: ["sim", "robot"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "predictor"
    image: lrognav/goal-predictor:0.1.0
    command: ["lrognav-goal-predictor"]

  planner:
    <<: *lrognav-service
    profiles: ["sim", "robot"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "planner"
    image: lrognav/planner:0.1.0
    command: ["lrognav-planner"]

  # The robot profile's camera (services/camera/README.md): the virtual world at the base's
  # odometry pose, or LROGNAV_CAMERA_SOURCE=opencv for RGB from a device with rendered depth.
  # That profile also wants LROGNAV_MAPPER_LOCKSTEP=false and LROGNAV_PLANNER_COMMAND_MODE=velocity.
  camera:
    <<: *lrognav-service
    profiles: ["robot"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "sim"
    image: lrognav/camera:0.1.0
    command: ["lrognav-camera"]
    environment:
      <<: *lrognav-env
      LROGNAV_CAMERA_SOURCE: ${LROGNAV_CAMERA_SOURCE:-virtual}
      LROGNAV_CAMERA_HOUSE: ${LROGNAV_CAMERA_HOUSE:-procedural:0}
      LROGNAV_CAMERA_WIDTH: "160"
      LROGNAV_CAMERA_HEIGHT: "120"
      MUJOCO_GL: egl

  kobuki:
    <<: *lrognav-service
    profiles: ["robot"]
    build:
      context: .
      dockerfile: deploy/Dockerfile
      target: runtime
      args:
        EXTRAS: "kobuki"
    image: lrognav/kobuki:0.1.0
    command: ["lrognav-kobuki"]
    environment:
      <<: *lrognav-env
      LROGNAV_KOBUKI_DEVICE: ${LROGNAV_KOBUKI_DEVICE:-/dev/kobuki}
      LROGNAV_KOBUKI_CMD_TIMEOUT_MS: "500"
    devices:
      - ${LROGNAV_KOBUKI_DEVICE_HOST:-/dev/kobuki}:/dev/kobuki

  ros2_bridge:
    <<: *lrognav-service
    profiles: ["sim", "robot"]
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
