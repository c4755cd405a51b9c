# A fleet spread over containers: a Zenoh router, the launcher (which spawns nothing and
# only hands out the epoch and judges the run), the physics and five vehicles, each its own
# container, all clients of the router. One scenario file is mounted into every container.
#
#   docker compose -f docker/compose.yaml up --build
#
# Endpoints come from the environment: RALLYPOINT_CONNECT / RALLYPOINT_MODE.
x-fleet: &fleet
  build: { context: .., dockerfile: docker/Dockerfile }
  image: rallypoint:latest
  environment:
    RALLYPOINT_CONNECT: ${RALLYPOINT_CONNECT:-tcp/router:7447}
    RALLYPOINT_MODE: client
  volumes:
    - ${SCENARIO:-../configs/paper-leaderless.toml}:/scenario.toml:ro
    - ./runs:/opt/rallypoint/runs
  depends_on: [router]

services:
  router:
    build: { context: .., dockerfile: docker/Dockerfile }
    image: rallypoint:latest
    command: ["router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]

  launcher:
    <<: *fleet
    command: ["up", "/scenario.toml", "--spawn", "none", "--fleet", "compose",
              "--ready-timeout", "120"]

  physics:
    <<: *fleet
    command: ["physics", "--config", "/scenario.toml", "--fleet", "compose"]

  vehicle-1:
    <<: *fleet
    command: ["vehicle", "--config", "/scenario.toml", "--fleet", "compose", "--id", "1"]
  vehicle-2:
    <<: *fleet
    command: ["vehicle", "--config", "/scenario.toml", "--fleet", "compose", "--id", "2"]
  vehicle-3:
    <<: *fleet
    command: ["vehicle", "--config", "/scenario.toml", "--fleet", "compose", "--id", "3"]
  vehicle-4:
    <<: *fleet
    command: ["vehicle", "--config", "/scenario.toml", "--fleet", "compose", "--id", "4"]
  vehicle-5:
    <<: *fleet
    command: ["vehicle", "--config", "/scenario.toml", "--fleet", "compose", "--id", "5"]
