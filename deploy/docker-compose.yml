# The PnR stack for one store: a Zenoh router (TLS, user/password, access control)
# and one service per process in client mode. Commands match deploy/stack.py (a test
# runs each of them as a local process against a router and does one recovery).
#
#   python -m deploy secrets --out deploy/secrets      # once per store
#   docker-compose -f deploy/docker-compose.yml --env-file deploy/secrets/compose.env up -d
#
# Checkpoints: copy a trained pretrained_model folder to the pnr-data volume at
# /data/checkpoints/ftact (docs/OPERATIONS.md, "Roll out a checkpoint").
#
# Secrets go to each container as compose secrets (/run/secrets/NAME), each only where
# it is needed: the router gets its certificate, its key and the user list; every other
# service the store's public CA certificate and its own password (environment); the
# console also its operators' logins. The
# CA's private key (secrets/ca.key) is named nowhere here: it stays on the host that ran
# `deploy secrets`. Images run as an unprivileged user.
#
# One robot, ghost-01: its sim robot, recorder and teleop bridge connect as its own
# users (sim_robot@ghost-01, ...), which may touch only its keys. More robots: `python -m
# deploy robots ID ...` writes an override with their services (docs/OPERATIONS.md).

x-python: &python  # the torch-free image (deploy/Dockerfile, target services)
  build: { context: .., dockerfile: deploy/Dockerfile, target: services }
  image: ghost-pnr:latest
  restart: unless-stopped
  volumes:
    - pnr-data:/data
  secrets: [store_ca]
  depends_on: [zenoh]

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    restart: unless-stopped
    command: ["-c", "/etc/pnr/zenoh/router.json5"]
    volumes:
      - ./zenoh:/etc/pnr/zenoh:ro
    secrets: [router_cert, router_key, zenoh_users]
    ports: ["7447:7447"]   # robots and operator consoles of the store connect here (TLS)

  sim_robot:
    <<: *python
    command: ["python", "-m", "sim_robot", "--robot-id", "ghost-01", "--clock", "realtime", "--scenario", "0"]
    environment:
      MUJOCO_GL: egl
      PNR_SIM_ZENOH__MODE: client
      PNR_SIM_ZENOH__CONNECT: '["tls/zenoh:7447"]'
      PNR_SIM_ZENOH__TLS_ROOT_CA: /run/secrets/store_ca
      PNR_SIM_ZENOH__USERNAME: sim_robot@ghost-01
      PNR_SIM_ZENOH__PASSWORD: ${ZENOH_PW_SIM_ROBOT_GHOST_01:?run python -m deploy secrets}
    healthcheck:
      test: ["CMD", "python", "-m", "deploy", "health", "sim_robot", "ghost-01", "--settings-of", "sim_robot"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 60s

  recorder:
    <<: *python
    command: ["python", "-m", "recorder", "record", "--robot-id", "ghost-01", "--out", "/data/episodes"]
    environment:
      PNR_REC_ZENOH__MODE: client
      PNR_REC_ZENOH__CONNECT: '["tls/zenoh:7447"]'
      PNR_REC_ZENOH__TLS_ROOT_CA: /run/secrets/store_ca
      PNR_REC_ZENOH__USERNAME: recorder@ghost-01
      PNR_REC_ZENOH__PASSWORD: ${ZENOH_PW_RECORDER_GHOST_01:?run python -m deploy secrets}
    stop_grace_period: 30s   # the episode file is finished on SIGTERM
    healthcheck:
      test: ["CMD", "python", "-m", "deploy", "health", "recorder", "ghost-01", "--settings-of", "recorder"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 30s

  teleop:
    <<: *python
    command: ["python", "-m", "services.teleop", "--scripted", "--robot-id", "ghost-01", "--operator", "scripted"]
    environment:
      PNR_TELEOP_CLAIM_CONTROL: "false"   # the supervisor hands control over on escalation
      PNR_TELEOP_ZENOH__MODE: client
      PNR_TELEOP_ZENOH__CONNECT: '["tls/zenoh:7447"]'
      PNR_TELEOP_ZENOH__TLS_ROOT_CA: /run/secrets/store_ca
      PNR_TELEOP_ZENOH__USERNAME: teleop@ghost-01
      PNR_TELEOP_ZENOH__PASSWORD: ${ZENOH_PW_TELEOP_GHOST_01:?run python -m deploy secrets}
    healthcheck:
      test: ["CMD", "python", "-m", "deploy", "health", "teleop", "ghost-01", "--settings-of", "services.teleop"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 30s

  policy_server:
    <<: *python
    build: { context: .., dockerfile: deploy/Dockerfile, target: policy }  # torch, lerobot
    image: ghost-pnr-policy:latest
    command: ["python", "-m", "services.policy_server"]
    environment:
      PNR_POLICY_CHECKPOINT_ROOTS: '["/data/checkpoints"]'  # nothing else is loaded
      PNR_POLICY_ZENOH__MODE: client
      PNR_POLICY_ZENOH__CONNECT: '["tls/zenoh:7447"]'
      PNR_POLICY_ZENOH__TLS_ROOT_CA: /run/secrets/store_ca
      PNR_POLICY_ZENOH__USERNAME: policy_server
      PNR_POLICY_ZENOH__PASSWORD: ${ZENOH_PW_POLICY_SERVER:?run python -m deploy secrets}
    healthcheck:
      test: ["CMD", "python", "-m", "deploy", "health", "policy_server", "policy-server", "--settings-of", "services.policy_server"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 60s

  supervisor:
    <<: *python
    command: ["python", "-m", "services.supervisor", "--host", "0.0.0.0", "--port", "8000", "--db", "/data/supervisor.sqlite", "--checkpoint", "/data/checkpoints/ftact"]
    environment:
      PNR_API_TOKEN: ${PNR_API_TOKEN:?set PNR_API_TOKEN (deploy/secrets/compose.env has one)}
      PNR_API_READ_TOKEN: ${PNR_API_READ_TOKEN:-}   # read-only (dashboards); empty: none
      PNR_SUPERVISOR_ZENOH__MODE: client
      PNR_SUPERVISOR_ZENOH__CONNECT: '["tls/zenoh:7447"]'
      PNR_SUPERVISOR_ZENOH__TLS_ROOT_CA: /run/secrets/store_ca
      PNR_SUPERVISOR_ZENOH__USERNAME: supervisor
      PNR_SUPERVISOR_ZENOH__PASSWORD: ${ZENOH_PW_SUPERVISOR:?run python -m deploy secrets}
    ports: ["8000:8000"]
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 30s

  console:
    <<: *python
    command: ["python", "-m", "services.console", "--host", "0.0.0.0", "--port", "8100", "--robot-id", "ghost-01", "--operators-file", "/run/secrets/console_operators"]
    secrets: [store_ca, console_operators]
    environment:
      PNR_CONSOLE_ZENOH__MODE: client
      PNR_CONSOLE_ZENOH__CONNECT: '["tls/zenoh:7447"]'
      PNR_CONSOLE_ZENOH__TLS_ROOT_CA: /run/secrets/store_ca
      PNR_CONSOLE_ZENOH__USERNAME: console
      PNR_CONSOLE_ZENOH__PASSWORD: ${ZENOH_PW_CONSOLE:?run python -m deploy secrets}
    ports: ["8100:8100"]   # operators' browsers (put TLS in front of it beyond the store LAN)
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8100/healthz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 30s

volumes:
  pnr-data: {}

secrets:
  store_ca: { file: ./secrets/ca.pem }        # public: clients check the router with it
  router_cert: { file: ./secrets/router.pem }
  router_key: { file: ./secrets/router.key }
  zenoh_users: { file: ./secrets/users.txt }
  console_operators: { file: ./secrets/operators.txt }  # name:token logins (deploy secrets --operator)
