# (.yml, not .yaml: every deploy/*.yaml is an `intercept up` manifest.)
# The example site (deploy/sites/example) in containers: one profile per host. On each host:
#   docker compose -f deploy/compose.yml --profile camera-host up -d      # or robot-r1, server
# Prerequisites on every host: /etc/intercept/tls (ca.crt and that host's .crt/.key from
# `intercept deploy certs --site deploy/sites/example/site.yaml`), /etc/intercept/*.yaml (the services' settings),
# and the image (`docker build -f deploy/Dockerfile -t intercept:0.1.0 .`).
# Host networking: the router listens on the host's address (tls/<address>:7447) and the services reach it on
# tls/127.0.0.1:7447, exactly as with `intercept up` or systemd. Not run in CI (no container engine there).
x-service: &service
  image: intercept:0.1.0
  network_mode: host
  restart: unless-stopped
  volumes:
    - /etc/intercept:/etc/intercept:ro
    - /var/lib/intercept:/var/lib/intercept
  environment:
    INTERCEPT_ZENOH_CONNECT: '["tls/127.0.0.1:7447"]'
    INTERCEPT_TLS_DIR: /etc/intercept/tls
    PYTHONUNBUFFERED: "1"

services:
  # ---------------------------------------------------------------- camera host
  router-camera-host:
    <<: *service
    profiles: [camera-host]
    command: [router, --config, deploy/sites/example/router-camera-host.json5]
  camera-cam0:
    <<: *service
    profiles: [camera-host]
    command: [service, camera, --id, cam0, --config, /etc/intercept/camera-cam0.yaml]
    depends_on: [router-camera-host]
  detector-cam0:
    <<: *service
    profiles: [camera-host]
    command: [service, detector, --id, cam0, --config, /etc/intercept/detector-cam0.yaml]
    depends_on: [router-camera-host]

  # ---------------------------------------------------------------- robot computer
  router-robot-r1:
    <<: *service
    profiles: [robot-r1]
    command: [router, --config, deploy/sites/example/router-robot-r1.json5]
  bridge-r1:
    <<: *service
    profiles: [robot-r1]
    command: [service, bridge, --id, r1, --config, /etc/intercept/bridge-r1.yaml]
    devices: ["/dev/ttyUSB0:/dev/ttyUSB0"]  # the robot's serial port
    group_add: [dialout]
    depends_on: [router-robot-r1]
  localizer-r1:
    <<: *service
    profiles: [robot-r1]
    command: [service, localizer, --id, r1, --config, /etc/intercept/localizer-r1.yaml]
    depends_on: [router-robot-r1]
  navigator-r1:
    <<: *service
    profiles: [robot-r1]
    command: [service, navigator, --id, r1, --config, /etc/intercept/navigator-r1.yaml]
    depends_on: [router-robot-r1]

  # ---------------------------------------------------------------- server
  router-server:
    <<: *service
    profiles: [server]
    command: [router, --config, deploy/sites/example/router-server.json5]
  mapstore-main:
    <<: *service
    profiles: [server]
    command: [service, mapstore, --id, main, --config, /etc/intercept/mapstore-main.yaml]
    depends_on: [router-server]
  console-main:
    <<: *service
    profiles: [server]
    command: [service, console, --id, main, --config, /etc/intercept/console-main.yaml]
    depends_on: [router-server]
  recorder-main:
    <<: *service
    profiles: [server]
    command: [service, recorder, --id, main, --config, /etc/intercept/recorder-main.yaml]
    depends_on: [router-server]
