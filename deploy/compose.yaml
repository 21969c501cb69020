# The one description of a deployment of the cell: one process per service, all on one Zenoh router.
#
#   docker compose -f deploy/compose.yaml up        # containers (see deploy/Dockerfile; untested here)
#   mp up [SERVICE ...] [--clock lockstep]          # the same services as local processes
#
# `mp up` reads this file itself (services/launcher): it runs `python` as the venv's interpreter, rewrites
# MP_CONNECT endpoints on a service name (tcp/router:7447) to loopback, and honours depends_on, healthcheck,
# restart, stop_signal and stop_grace_period as Docker does.
#
# Variables (compose interpolation, from the environment):
#   MP_CELL              cell id, the key-space prefix mp/<cell>            (cell0)
#   MP_CLOCK             realtime | lockstep; `mp up --clock` sets it       (realtime)
#   MP_CONNECT           where services find the router                    (tcp/router:7447)
#   MP_ROUTER_PORT       router port                                        (7447)
#   MP_SCENARIO, MP_SEED the sim's scenario and seed, also recorded         (empty, 0)
#   MP_SIM_WAIT_MEMBERS  lockstep: ticks start once this many drivers joined (0; 4 = both arms and hands)
#   MP_PERIOD_MS         control period (4 ms = 250 Hz: seven processes keep up on two cores; physics 1 kHz)
#   MP_RUNS_DIR          where the recorder writes its MCAP files           (runs)
#   MP_CAMERA_HZ         head camera frames on the bus (and so in the trace), Hz of sim time (0: none)
#
# Every healthcheck is `mp ps --alive <name>`: healthy once the service's liveliness token mp/<cell>/alive/<name>
# is on the bus.  Start order: router, then sim and recorder, then the drivers.

name: mp

x-service: &service
  build:
    context: ..
    dockerfile: deploy/Dockerfile
    args: {MP_REVISION: "${MP_REVISION:-unknown}"}
  restart: on-failure
  stop_signal: SIGINT
  stop_grace_period: 10s

x-health: &health
  interval: 10s
  timeout: 10s
  retries: 3
  start_period: 60s
  start_interval: 500ms

x-after-router: &after-router
  router: {condition: service_healthy}

x-after-sim: &after-sim
  router: {condition: service_healthy}
  sim: {condition: service_healthy}

services:
  router:
    <<: *service
    command: [python, -m, services.router, --listen, "tcp/0.0.0.0:${MP_ROUTER_PORT:-7447}"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
    ports: ["${MP_ROUTER_PORT:-7447}:${MP_ROUTER_PORT:-7447}"]
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, router]
      start_period: 20s

  sim:
    <<: *service
    command: [python, -m, services.sim, --scenario, "${MP_SCENARIO:-empty}", --seed, "${MP_SEED:-0}",
              --clock, "${MP_CLOCK:-realtime}", --wait-members, "${MP_SIM_WAIT_MEMBERS:-0}",
              --period-ms, "${MP_PERIOD_MS:-4}", --camera-stream-hz, "${MP_CAMERA_HZ:-0}"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
      MUJOCO_GL: ${MUJOCO_GL:-egl}
    depends_on: *after-router
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, sim]

  perception:
    <<: *service
    # Objects, approach vectors and caps from the head camera's snapshots (Sec. 3.4.1-3.4.3); idle until queried.
    command: [python, -m, services.perception]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on: *after-sim
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, perception]

  arm-right:
    <<: *service
    command: [python, -m, services.arm, --side, right, --clock, "${MP_CLOCK:-realtime}"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on: *after-sim
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, arm-right]

  arm-left:
    <<: *service
    command: [python, -m, services.arm, --side, left, --clock, "${MP_CLOCK:-realtime}"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on: *after-sim
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, arm-left]

  hand-right:
    <<: *service
    command: [python, -m, services.hand, --side, right, --clock, "${MP_CLOCK:-realtime}"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on: *after-sim
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, hand-right]

  hand-left:
    <<: *service
    command: [python, -m, services.hand, --side, left, --clock, "${MP_CLOCK:-realtime}"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on: *after-sim
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, hand-left]

  executor-right:
    <<: *service
    # Runs primitives on the right arm and hand (issue 3); a commander in their lockstep scopes.
    command: [python, -m, services.executor, --embodiment, torso/right]  # period: from the clock
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on:
      router: {condition: service_healthy}
      arm-right: {condition: service_healthy}
      hand-right: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, executor-right]

  executor-left:
    <<: *service
    # Runs primitives on the left arm and hand (issue 3); a commander in their lockstep scopes.
    command: [python, -m, services.executor, --embodiment, torso/left]  # period: from the clock
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on:
      router: {condition: service_healthy}
      arm-left: {condition: service_healthy}
      hand-left: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, executor-left]

  broker:
    <<: *service
    # Takes plans over the bus (mp submit) and walks them on the executors; plans persist in SQLite.
    command: [python, -m, services.broker, --db, "${MP_RUNS_DIR:-runs}/broker.sqlite"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on:
      router: {condition: service_healthy}
      executor-right: {condition: service_healthy}
      executor-left: {condition: service_healthy}
    volumes: ["../runs:/app/runs"]
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, broker]

  recorder:
    <<: *service
    # After the router only: it needs nothing else, and starts alongside the sim.
    command: [python, -m, services.recorder, --output-dir, "${MP_RUNS_DIR:-runs}",
              --scenario, "${MP_SCENARIO:-empty}", --seed, "${MP_SEED:-0}"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on: *after-router
    volumes: ["../runs:/app/runs"]
    # Time to close the MCAP file whole.
    stop_grace_period: 20s
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, recorder]
