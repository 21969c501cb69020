# The Panda cell (models/panda.xml): one Franka Panda arm (built from example-robot-data's URDF by
# common/urdf_import.py) with a parallel-jaw gripper, at the torso cell's table and head camera.  The same
# shape as deploy/compose.yaml, one arm side, `arm`:
#
#   mp up -f deploy/compose.panda.yaml [SERVICE ...] [--clock lockstep]
#   mp primitives --embodiment panda/arm
#
# Variables: those of deploy/compose.yaml (MP_SIM_WAIT_MEMBERS: 2 = the arm and the hand).  Run it with a
# cell id of its own (MP_CELL) to share a router with the torso cell.

name: mp-panda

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
    command: [python, -m, services.sim, --cell-model, panda, --scenario, "${MP_SCENARIO:-empty}",
              --seed, "${MP_SEED:-0}",
              --clock, "${MP_CLOCK:-realtime}", --wait-members, "${MP_SIM_WAIT_MEMBERS:-0}",
              --period-ms, "${MP_PERIOD_MS:-4}"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
      MUJOCO_GL: ${MUJOCO_GL:-egl}
    depends_on: *after-router
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, sim]

  arm-arm:
    <<: *service
    command: [python, -m, services.arm, --side, arm, --cell-model, panda, --clock, "${MP_CLOCK:-realtime}"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on: *after-sim
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, arm-arm]

  hand-arm:
    <<: *service
    command: [python, -m, services.hand, --side, arm, --cell-model, panda, --clock, "${MP_CLOCK:-realtime}"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on: *after-sim
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, hand-arm]

  executor-arm:
    <<: *service
    # Runs primitives on the Panda and its gripper; a commander in their lockstep scopes.
    command: [python, -m, services.executor, --embodiment, panda/arm]  # period: from the clock
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on:
      router: {condition: service_healthy}
      arm-arm: {condition: service_healthy}
      hand-arm: {condition: service_healthy}
    healthcheck:
      <<: *health
      test: [CMD, mp, ps, --alive, executor-arm]

  broker:
    <<: *service
    # Takes plans over the bus (mp submit) and walks them on the executors; plans persist in SQLite.
    command: [python, -m, services.broker, --db, "${MP_RUNS_DIR:-runs}/broker.sqlite"]
    environment:
      MP_CELL: ${MP_CELL:-cell0}
      MP_CONNECT: ${MP_CONNECT:-tcp/router:7447}
    depends_on:
      router: {condition: service_healthy}
      executor-arm: {condition: service_healthy}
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
