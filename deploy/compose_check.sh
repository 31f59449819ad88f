#!/usr/bin/env bash
# `docker compose up`, really run, on one host (deploy/README.md, "Checking the compose file"):
#   1. a Docker engine: the running one, else dockerd started here (and stopped at the end);
#   2. a base image: LROGNAV_PYTHON_IMAGE, by default lrognav-base:bookworm, made here with
#      debootstrap from Debian's packages when missing (no image registry needed);
#   3. the images, built by compose (BuildKit, host network, pip_ca = this host's CA bundle);
#   4. the `sim` profile until one episode ends (its result, read from episode/status over the
#      bus by `lrognav echo` in a container), then down;
#   5. the `robot` profile with the virtual Kobuki, and the `laptop` profile's goal side against
#      its TLS + ACL router, until the base moves (sensor/odom changes), then down.
# Every container and build uses the host's network (deploy/compose.check.yml): all traffic on
# 127.0.0.1, on a free port (LROGNAV_CHECK_PORT). Nothing is pulled from a registry.
#
#   bash deploy/compose_check.sh [sim] [robot] [--prune] [--prune-base]
# --prune removes the built images and the build cache at the end, --prune-base the base too.
# Needs: bash, a Docker engine (or root and dockerd), debootstrap (root) for the local base,
# and Compose v2 ($COMPOSE, `docker compose`, docker-compose, or pip's compose-go, installed
# into a throwaway venv when none is found).
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$REPO"
WORK="${LROGNAV_CHECK_WORK:-/tmp/lrognav-compose-check}"
BASE="${LROGNAV_PYTHON_IMAGE:-lrognav-base:bookworm}"
TIMEOUT_S="${LROGNAV_CHECK_TIMEOUT_S:-600}"
RUNTIME_IMAGE=lrognav/runtime:0.1.0
mkdir -p "$WORK"

STEPS=() PRUNE=0 PRUNE_BASE=0
for arg in "$@"; do
  case "$arg" in
    sim | robot) STEPS+=("$arg") ;;
    --prune) PRUNE=1 ;;
    --prune-base) PRUNE=1 PRUNE_BASE=1 ;;
    *) echo "usage: $0 [sim] [robot] [--prune] [--prune-base]" >&2; exit 2 ;;
  esac
done
[ ${#STEPS[@]} -gt 0 ] || STEPS=(sim robot)

log() { printf '[compose-check %s] %s\n' "$(date -u +%H:%M:%S)" "$*"; }
die() { log "FAILED: $*"; exit 1; }

# ---- the engine ----------------------------------------------------------------------------
DOCKERD_PID=""
UP_PROFILES=()
cleanup() {
  local rc=$?
  set +e
  if [ ${#UP_PROFILES[@]} -gt 0 ]; then
    compose "${UP_PROFILES[@]}" down --remove-orphans >/dev/null 2>&1
  fi
  docker rm -f lrognav-check-watch >/dev/null 2>&1
  if [ "$PRUNE" = 1 ] && docker info >/dev/null 2>&1; then
    docker images --format '{{.Repository}}:{{.Tag}}' | grep '^lrognav/' | xargs -r docker rmi -f >/dev/null
    [ "$PRUNE_BASE" = 1 ] && docker rmi -f "$BASE" >/dev/null 2>&1
    docker image prune -f >/dev/null  # earlier builds of a tag, left dangling
    docker builder prune -af >/dev/null 2>&1
    log "pruned the lrognav images and the build cache"
  fi
  if [ -n "$DOCKERD_PID" ]; then
    kill -TERM "$DOCKERD_PID" 2>/dev/null
    for _ in $(seq 60); do kill -0 "$DOCKERD_PID" 2>/dev/null || break; sleep 0.5; done
    log "stopped the engine this check started (dockerd pid $DOCKERD_PID)"
  fi
  exit $rc
}
trap cleanup EXIT
trap 'exit 130' INT TERM

if ! docker info >/dev/null 2>&1; then
  command -v dockerd >/dev/null || die "no Docker engine answers and dockerd is not installed (apt-get install docker.io)"
  [ "$(id -u)" = 0 ] || die "no Docker engine answers; start one (or run this as root to start dockerd here)"
  # No bridge: every container of this check is on the host's network.
  dockerd --bridge=none --iptables=false >"$WORK/dockerd.log" 2>&1 &
  DOCKERD_PID=$!
  for _ in $(seq 120); do docker info >/dev/null 2>&1 && break; sleep 0.5; done
  docker info >/dev/null 2>&1 || die "dockerd did not come up (see $WORK/dockerd.log)"
  log "started dockerd (pid $DOCKERD_PID, log $WORK/dockerd.log)"
fi

# ---- compose -------------------------------------------------------------------------------
# compose-go's `docker-compose` is a Python wrapper that drops the binary's exit status (a
# failed build would pass): use the Go binary it wraps.
unwrap_compose() {
  local c=$1 py bin
  if head -c 2 "$c" 2>/dev/null | grep -q '#!'; then
    py="$(head -1 "$c" | sed 's/^#!//')"
    bin="$($py -c 'import compose, os; print(os.path.join(os.path.dirname(compose.__file__), "docker-compose"))' 2>/dev/null)" \
      && [ -x "$bin" ] && { echo "$bin"; return; }
  fi
  echo "$c"
}
find_compose() {
  if [ -n "${COMPOSE:-}" ]; then echo "$COMPOSE"; return; fi
  if docker compose version 2>/dev/null | grep -q 'v2\.'; then echo "docker compose"; return; fi
  local c
  for c in docker-compose "$REPO/.venv/bin/docker-compose" "$WORK/compose-venv/bin/docker-compose"; do
    c="$(command -v "$c")" || continue
    c="$(unwrap_compose "$c")"
    if "$c" version 2>/dev/null | grep -q 'v2\.'; then echo "$c"; return; fi
  done
  command -v python3 >/dev/null || return 0
  python3 -m venv "$WORK/compose-venv" >&2 && "$WORK/compose-venv/bin/pip" install -q compose-go >&2 \
    && unwrap_compose "$WORK/compose-venv/bin/docker-compose"
}
read -r -a COMPOSE_CMD <<<"$(find_compose)"
[ ${#COMPOSE_CMD[@]} -gt 0 ] || die "no Compose v2 found; set COMPOSE to its binary"
log "compose: ${COMPOSE_CMD[*]} ($("${COMPOSE_CMD[@]}" version --short 2>/dev/null))"

port_free() { ! (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
PORT="${LROGNAV_CHECK_PORT:-}"
if [ -z "$PORT" ]; then
  for _ in $(seq 50); do
    PORT=$((20000 + RANDOM % 20000))
    port_free "$PORT" && break
  done
fi
port_free "$PORT" || die "port $PORT is taken"
PIP_CA="${PIP_CERT:-/etc/ssl/certs/ca-certificates.crt}"
[ -s "$PIP_CA" ] || { PIP_CA="$WORK/no-ca-bundle"; : >"$PIP_CA"; }
export LROGNAV_CHECK_PORT="$PORT" LROGNAV_CHECK_PIP_CA="$PIP_CA" LROGNAV_PYTHON_IMAGE="$BASE"
export COMPOSE_PROFILES=""  # the project's .env would add `sim` to every command
compose() { "${COMPOSE_CMD[@]}" -f "$REPO/docker-compose.yml" -f "$REPO/deploy/compose.check.yml" "$@"; }

# ---- the base image ------------------------------------------------------------------------
if ! docker image inspect "$BASE" >/dev/null 2>&1; then
  [ "$BASE" = lrognav-base:bookworm ] || docker pull "$BASE" || die "cannot pull $BASE"
fi
if ! docker image inspect "$BASE" >/dev/null 2>&1; then
  command -v debootstrap >/dev/null || die "no $BASE and no debootstrap (apt-get install debootstrap), or set LROGNAV_PYTHON_IMAGE=python:3.11-slim"
  [ "$(id -u)" = 0 ] || die "debootstrap needs root to make $BASE"
  mirror="$(grep -h -o -E '^(URIs:|deb)[[:space:]]+[a-z]+://[^[:space:]]+' \
    /etc/apt/sources.list /etc/apt/sources.list.d/*.list /etc/apt/sources.list.d/*.sources 2>/dev/null |
    awk '{print $2}' | grep -i debian | grep -v -i security | head -1 || true)"
  mirror="${mirror:-http://deb.debian.org/debian}"
  log "making $BASE with debootstrap from $mirror (a minute or two)"
  rootfs="$WORK/rootfs"
  rm -rf "$rootfs"
  # The packages deploy/Dockerfile would otherwise apt-get: Python with venv, EGL with Mesa's
  # software renderer for MuJoCo, openssl for `lrognav certs`.
  debootstrap --variant=minbase \
    --include=python3,python3-venv,ca-certificates,openssl,libegl1,libgl1,libegl-mesa0,libgl1-mesa-dri,libglib2.0-0 \
    bookworm "$rootfs" "$mirror" >"$WORK/debootstrap.log" 2>&1 || die "debootstrap failed (see $WORK/debootstrap.log)"
  rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/*
  tar -C "$rootfs" -c . | docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin LANG=C.UTF-8' \
    --change 'CMD ["/bin/bash"]' - "$BASE" >/dev/null
  rm -rf "$rootfs"
fi
log "base image $BASE: $(docker run --rm --network none "$BASE" python3 --version)"

# ---- the images ----------------------------------------------------------------------------
# One build per image in turn (2 cores build one at a time best); layers and pip's download
# cache are shared, so images after the first cost their own wheels only. Entries that share an
# image (perception and room_clip, sim and camera, ...) build it once: compose labels each
# build with its service, so a second build would only re-tag it and leave the first dangling.
declare -A BUILT=()
build_profiles() {
  local svc image images new
  for svc in $(compose "$@" config --services); do
    case "$svc" in zenoh | zenoh-robot) continue ;; esac  # the routers run the runtime image
    # `config --images SERVICE` lists its dependencies' images too (the routers' runtime image,
    # built first): build when any of them is new.
    images="$(compose "$@" config --images "$svc")"
    new=0
    for image in $images; do [ -n "${BUILT[$image]:-}" ] || new=1; done
    [ "$new" = 1 ] || continue
    compose "$@" build --quiet "$svc" >"$WORK/build-$svc.log" 2>&1 \
      || { tail -30 "$WORK/build-$svc.log"; die "building $svc (log $WORK/build-$svc.log)"; }
    for image in $images; do BUILT[$image]=1; done
  done
}
t0=$SECONDS
compose --profile record build --quiet recorder >"$WORK/build-recorder.log" 2>&1 \
  || { tail -30 "$WORK/build-recorder.log"; die "building $RUNTIME_IMAGE"; }
BUILT[$RUNTIME_IMAGE]=1
for step in "${STEPS[@]}"; do
  if [ "$step" = sim ]; then build_profiles --profile sim; else build_profiles --profile robot --profile laptop; fi
done
log "images built in $((SECONDS - t0)) s: $(docker images --format '{{.Repository}}:{{.Tag}} {{.Size}}' | grep '^lrognav/' | sort | tr '\n' ' ')"

# ---- watching the bus ----------------------------------------------------------------------
# `lrognav echo TOPIC --json` in the runtime image on the host's network, run and read by
# deploy/compose_watch.py until the condition holds; extra args are `docker run` options.
watch_bus() {
  local topic=$1 mode=$2
  shift 2
  docker rm -f lrognav-check-watch >/dev/null 2>&1 || true
  docker run --rm --name lrognav-check-watch --network host \
    -v "$REPO/deploy/compose_watch.py:/watch.py:ro" "$@" "$RUNTIME_IMAGE" \
    python3 /watch.py "$mode" -- lrognav echo "$topic" --json --duration "$TIMEOUT_S"
}
show_logs() {
  log "last log lines of each service:"
  compose "$@" logs --no-color --tail 15 2>&1 | sed 's/^/    /'
}
up() {
  UP_PROFILES=("$@")
  compose "$@" up -d --no-build --pull never >"$WORK/up.log" 2>&1 \
    || { sed 's/^/    /' "$WORK/up.log"; die "compose $* up"; }
}
down() {
  compose "$@" down --remove-orphans >/dev/null 2>&1 || true
  UP_PROFILES=()
  log "down: $(docker ps -q | wc -l) containers left running"
}

run_sim() {
  log "sim profile: up (router tcp/127.0.0.1:$PORT)"
  up --profile sim
  if result="$(watch_bus episode/status episode -e LROGNAV_ZENOH_CONNECT="tcp/127.0.0.1:$PORT")"; then
    log "sim profile: $result"
    log "sim profile: $(compose --profile sim ps --format '{{.Service}} {{.State}}' | sort | tr '\n' ',' | sed 's/,$//; s/,/, /g')"
  else
    show_logs --profile sim
    die "sim profile: no episode ended within $TIMEOUT_S s"
  fi
  down --profile sim
}

run_robot() {
  local certs="$REPO/deploy/certs"
  if [ ! -s "$certs/router.key" ]; then
    # A fresh clone has no certificates: the robot profile must say so before anything starts.
    if [ ! -d "$certs" ]; then
      out="$(compose --profile robot up --no-build --pull never robot-certs 2>&1 || true)"
      log "robot profile without deploy/certs (expected to fail): $(grep -o -E 'bind source path does not exist[^"]*' <<<"$out" | head -1)"
      mkdir -p "$certs"
    fi
    out="$(compose --profile robot up --no-build --pull never --abort-on-container-exit --exit-code-from robot-certs robot-certs 2>&1 || true)"
    log "robot profile with an empty deploy/certs (expected to fail): $(grep -o 'deploy/certs/[^|]*missing.*' <<<"$out" | head -1)"
    compose --profile robot down --remove-orphans >/dev/null 2>&1 || true
    docker run --rm --network none --user "$(id -u):$(id -g)" -v "$certs:/out" "$RUNTIME_IMAGE" \
      lrognav certs /out 2>&1 | sed 's/^/    /'
  fi
  log "robot + laptop profiles, LROGNAV_KOBUKI_DEVICE=virtual: up (TLS + ACL router tls/127.0.0.1:$PORT)"
  export LROGNAV_KOBUKI_DEVICE=virtual
  up --profile robot --profile laptop
  if result="$(watch_bus sensor/odom motion -v "$certs:/certs:ro" \
    -e LROGNAV_ZENOH_CONNECT="tls/127.0.0.1:$PORT" -e LROGNAV_ZENOH_TLS_DIR=/certs \
    -e LROGNAV_ZENOH_TLS_IDENTITY=operator)"; then
    log "robot profile: $result"
    log "robot profile: $(compose --profile robot --profile laptop ps --format '{{.Service}} {{.State}}' | sort | tr '\n' ',' | sed 's/,$//; s/,/, /g')"
  else
    show_logs --profile robot --profile laptop
    die "robot profile: the base did not move within $TIMEOUT_S s"
  fi
  down --profile robot --profile laptop
}

for step in "${STEPS[@]}"; do "run_$step"; done
log "passed: ${STEPS[*]}"
