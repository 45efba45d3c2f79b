# mrc: router + services. Two ways to run the same file:
#   docker compose -f deploy/compose.yaml up --build     (containers; copy .env.example to .env)
#   mrc up -f deploy/compose.yaml                         (local processes, no Docker)
# Settings users change are `${VAR:-default}`; see .env.example. Compose ignores `x-` keys;
# `x-mrc` holds what `mrc up` needs beyond compose (readiness, stop order, waits).
name: mrc

x-mrc:
  router: router              # mrc up replaces this service with an embedded `mrc router`
  robot: ${MRC_ROBOT:-r1}
  ready_timeout: 60           # s for a service's liveliness token to appear (two busy cores)
  stop_timeout: 10            # s from SIGINT to SIGTERM (a service's stop_grace_period wins)
  kill_timeout: 5             # s from SIGTERM to SIGKILL
  backoff: {initial: 0.5, max: 10, reset: 10}
  # Operator first, so the robot is not driven while the rest stop; recorder last of all.
  stop_order: [stick, controller, simulator, safety, view, recorder]
  # `mrc up --secure`: the router with credentials and an ACL; each service logs in as the
  # user of its name with its password from env_file (both made by `mrc secrets`).
  secure:
    router_config: ${MRC_SECURE_ROUTER_CONFIG:-./router-secure.json5}
    env_file: ${MRC_SECURE_ENV_FILE:-./secrets/credentials.env}
    watcher: monitor          # the read-only user mrc up watches liveliness tokens as
    users: {view: monitor}    # the Foxglove view only reads
  services:
    recorder: {alive: recorder}
    safety: {alive: safety}
    simulator: {alive: simulator}
    controller: {alive: controller}
    stick: {alive: stick}
    view: {ready_line: "serving ws://"}

x-mrc-image: &image
  image: mrc:${MRC_TAG:-latest}
  build:
    context: ..
    dockerfile: deploy/Dockerfile

x-mrc-environment: &environment
  MRC_CONNECT: tcp/router:7447
  MRC_ROBOT: ${MRC_ROBOT:-r1}
  MRC_CONFIG: /etc/mrc/mrc.toml
  MRC_USER:                   # no value: passed through from the shell when set
  MRC_PASSWORD:

# Router, simulator, controller, stick reader and safety monitor: SCHED_FIFO at
# MRC_RT_PRIORITY for real-time runs (0 = normal scheduling). Containers need the SYS_NICE
# capability for it (cap_add below).
x-mrc-rt-environment: &rt-environment
  <<: *environment
  MRC_RT_PRIORITY: ${MRC_RT_PRIORITY:-0}

x-mrc-config: &config ${MRC_CONFIG_FILE:-./mrc.toml}:/etc/mrc/mrc.toml:ro

services:
  router:
    <<: *image
    command: [router, --listen, "tcp/0.0.0.0:7447", --rt-priority, "${MRC_RT_PRIORITY:-0}"]
    ports: ["${MRC_ROUTER_PORT:-7447}:7447"]
    cap_add: [SYS_NICE]
    restart: unless-stopped

  recorder:
    <<: *image
    command: [record, --out, /data/runs]
    environment: *environment
    volumes:
      - *config
      - ${MRC_RUNS_DIR:-../runs}:/data/runs
    depends_on: [router]
    restart: on-failure

  safety:
    <<: *image
    command: [safety]
    environment: *rt-environment
    cap_add: [SYS_NICE]
    volumes: [*config]
    depends_on: [router]
    restart: on-failure

  simulator:
    <<: *image
    command: [simulator, --course, "${MRC_COURSE:-corridor}", --seed, "${MRC_SEED:-0}"]
    environment: *rt-environment
    cap_add: [SYS_NICE]
    volumes: [*config]
    depends_on: [router, recorder, safety]
    restart: on-failure

  controller:
    <<: *image
    command: [controller, --condition, "${MRC_CONDITION:-a3}"]
    environment: *rt-environment
    cap_add: [SYS_NICE]
    volumes: [*config]
    depends_on: [simulator]
    restart: on-failure

  # MRC_STICK_SOURCE=console: a person drives from the web console (mrc console) this
  # process then serves at MRC_CONSOLE_PORT; beyond loopback (Docker: MRC_CONSOLE_HOST=0.0.0.0)
  # the URL it prints carries a token.
  stick:
    <<: *image
    command: [stick, --source, "${MRC_STICK_SOURCE:-operator:${MRC_OPERATOR:-1}}"]
    environment:
      <<: *rt-environment
      MRC_CONDITION: ${MRC_CONDITION:-a3}   # what a synthetic operator is told the robot does
      MRC_CONSOLE_HOST: ${MRC_CONSOLE_HOST:-127.0.0.1}
      MRC_CONSOLE_PORT: ${MRC_CONSOLE_PORT:-8090}
      MRC_CONSOLE_TOKEN: ${MRC_CONSOLE_TOKEN:-}
      MRC_CONSOLE_HIDE_CONDITION: ${MRC_CONSOLE_HIDE_CONDITION:-}
    ports: ["${MRC_CONSOLE_PORT:-8090}:${MRC_CONSOLE_PORT:-8090}"]
    cap_add: [SYS_NICE]
    volumes: [*config]
    depends_on: [controller]
    restart: on-failure
    stdin_open: true          # the keyboard source reads the terminal
    tty: true

  # The live system for the Foxglove app / Lichtblick (docs/foxglove-live.md): Open
  # connection -> Foxglove WebSocket -> ws://127.0.0.1:8765. `mrc up --no-view` skips it.
  view:
    <<: *image
    command: [view, --host, "${MRC_VIEW_HOST:-127.0.0.1}", --port, "${MRC_VIEW_PORT:-8765}"]
    environment: *environment
    volumes: [*config]
    ports: ["${MRC_VIEW_PORT:-8765}:${MRC_VIEW_PORT:-8765}"]
    depends_on: [router]
    restart: on-failure
