# The simulated rig, one container per process: hub, world, recorder, encoder, policy and
# supervisor, on the host network (Zenoh's hub at tcp/127.0.0.1:7447, as `blindswitch up`).
# To host the policy on another machine, leave the `policy` service out here and run it there
# (README, "A policy on another machine"); the encoder stays beside the world, so only the
# features cross the link.
#
#   scripts/build-image.sh                      # the image, from the release binary
#   podman-compose -f deploy/compose/compose.yaml up -d     (or: docker compose -f ... up -d)
#   blindswitch eval --external --protocol deploy/protocols/smoke.toml
#   blindswitch results
#   podman-compose -f deploy/compose/compose.yaml down      # the results stay on their volume
#
# With podman on a machine whose cgroups or rlimits it cannot manage (these build machines),
# export CONTAINERS_CONF=deploy/compose/containers.conf first. `make test-deploy` runs all of
# the above. For the real rig, add the `real` profile's drivers (see the hand and tactile
# services at the end, commented out): they need the CAN interface and the XELA server.
name: blindswitch

x-rig: &rig
  image: localhost/blindswitch:latest
  network_mode: host
  environment:
    BS_RIG: sim
    BS_LOG: info,zenoh=warn
    # The hub's port on the host (BS_HUB_PORT=7448 podman-compose ... up, to run beside another rig).
    BS_HUB_LISTEN: tcp/127.0.0.1:${BS_HUB_PORT:-7447}
    BS_ZENOH_CONNECT: tcp/127.0.0.1:${BS_HUB_PORT:-7447}
  # The working directory is /data: the models are in the image (/data/models), the results
  # database and the recordings on volumes that outlive the containers.
  volumes:
    - results:/data/results
    - recordings:/data/recordings
  stop_signal: SIGTERM
  stop_grace_period: 10s

services:
  hub:
    <<: *rig
    command: ["hub"]
    healthcheck:
      test: ["CMD", "/usr/bin/blindswitch", "services", "--json"]
      interval: 5s
      timeout: 5s
      retries: 5

  world:
    <<: *rig
    command: ["service", "world"]
    depends_on: [hub]
    healthcheck:
      test: ["CMD", "/usr/bin/blindswitch", "services", "--require", "world"]
      interval: 5s
      timeout: 5s
      retries: 5

  recorder:
    <<: *rig
    command: ["service", "recorder"]
    depends_on: [hub]
    healthcheck:
      test: ["CMD", "/usr/bin/blindswitch", "services", "--require", "recorder"]
      interval: 5s
      timeout: 5s
      retries: 5

  encoder:
    <<: *rig
    command: ["service", "encoder"]
    depends_on: [hub]
    healthcheck:
      test: ["CMD", "/usr/bin/blindswitch", "services", "--require", "encoder"]
      interval: 5s
      timeout: 5s
      retries: 5

  policy:
    <<: *rig
    command: ["service", "policy"]
    depends_on: [hub]
    healthcheck:
      test: ["CMD", "/usr/bin/blindswitch", "services", "--require", "policy"]
      interval: 5s
      timeout: 5s
      retries: 5

  supervisor:
    <<: *rig
    command: ["service", "supervisor"]
    depends_on: [hub, world]
    healthcheck:
      test: ["CMD", "/usr/bin/blindswitch", "services", "--require", "supervisor"]
      interval: 5s
      timeout: 5s
      retries: 5

  # The real rig's drivers (BS_RIG: real for every service, and no world):
  # hand:
  #   <<: *rig
  #   command: ["service", "hand"]
  #   environment: { BS_RIG: real }
  #   cap_add: [NET_ADMIN]        # SocketCAN; cannelloni:HOST:PORT needs nothing
  # tactile:
  #   <<: *rig
  #   command: ["service", "tactile"]
  #   environment: { BS_RIG: real }

volumes:
  results:
  recordings:
