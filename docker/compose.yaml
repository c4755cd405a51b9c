# A secure fleet spread over containers: a Zenoh router (TLS only, client certificates
# required, an access-control list cut from the scenario's graph), the launcher (which
# spawns nothing and only hands out the epoch and judges the run), the physics and five
# vehicles, each its own container and a client of the router. One scenario file is
# mounted into every container; each container gets only its own key, as a secret.
#
# Once, on the host (the CA key is never written; docs/runtime.md, "Security"):
#   rallypoint certs configs/paper-leaderless.toml --fleet compose --host router \
#       --out docker/secrets
# then:
#   docker compose -f docker/compose.yaml up --build
#
# Endpoints come from the environment: RALLYPOINT_CONNECT / RALLYPOINT_MODE.
x-fleet: &fleet
  build: { context: .., dockerfile: docker/Dockerfile }
  image: rallypoint:latest
  environment:
    RALLYPOINT_CONNECT: ${RALLYPOINT_CONNECT:-tls/router:7447}
    RALLYPOINT_MODE: client
  volumes:
    - ${SCENARIO:-../configs/paper-leaderless.toml}:/scenario.toml:ro
    - ./runs:/opt/rallypoint/runs
  depends_on: [router]

secrets:
  ca: { file: ./secrets/ca.crt }
  router-crt: { file: ./secrets/router.crt }
  router-key: { file: ./secrets/router.key }
  launcher-crt: { file: ./secrets/launcher.crt }
  launcher-key: { file: ./secrets/launcher.key }
  physics-crt: { file: ./secrets/physics.crt }
  physics-key: { file: ./secrets/physics.key }
  vehicle-1-crt: { file: ./secrets/vehicle-1.crt }
  vehicle-1-key: { file: ./secrets/vehicle-1.key }
  vehicle-2-crt: { file: ./secrets/vehicle-2.crt }
  vehicle-2-key: { file: ./secrets/vehicle-2.key }
  vehicle-3-crt: { file: ./secrets/vehicle-3.crt }
  vehicle-3-key: { file: ./secrets/vehicle-3.key }
  vehicle-4-crt: { file: ./secrets/vehicle-4.crt }
  vehicle-4-key: { file: ./secrets/vehicle-4.key }
  vehicle-5-crt: { file: ./secrets/vehicle-5.crt }
  vehicle-5-key: { file: ./secrets/vehicle-5.key }

services:
  router:
    build: { context: .., dockerfile: docker/Dockerfile }
    image: rallypoint:latest
    command: ["router", "--listen", "tls/0.0.0.0:7447", "--config", "/scenario.toml",
              "--fleet", "compose", "--cert", "/run/secrets/router-crt", "--key", "/run/secrets/router-key",
              "--ca", "/run/secrets/ca"]
    volumes:
      - ${SCENARIO:-../configs/paper-leaderless.toml}:/scenario.toml:ro
    secrets: [ca, router-crt, router-key]
    ports: ["7447:7447"]

  launcher:
    <<: *fleet
    command: ["up", "/scenario.toml", "--spawn", "none", "--fleet", "compose", "--secure",
              "--ready-timeout", "120", "--cert", "/run/secrets/launcher-crt", "--key", "/run/secrets/launcher-key",
              "--ca", "/run/secrets/ca"]
    secrets: [ca, launcher-crt, launcher-key]

  physics:
    <<: *fleet
    command: ["physics", "--config", "/scenario.toml", "--fleet", "compose",
              "--cert", "/run/secrets/physics-crt", "--key", "/run/secrets/physics-key",
              "--ca", "/run/secrets/ca"]
    secrets: [ca, physics-crt, physics-key]

  vehicle-1:
    <<: *fleet
    command: ["vehicle", "--config", "/scenario.toml", "--fleet", "compose", "--id", "1",
              "--cert", "/run/secrets/vehicle-1-crt", "--key", "/run/secrets/vehicle-1-key",
              "--ca", "/run/secrets/ca"]
    secrets: [ca, vehicle-1-crt, vehicle-1-key]

  vehicle-2:
    <<: *fleet
    command: ["vehicle", "--config", "/scenario.toml", "--fleet", "compose", "--id", "2",
              "--cert", "/run/secrets/vehicle-2-crt", "--key", "/run/secrets/vehicle-2-key",
              "--ca", "/run/secrets/ca"]
    secrets: [ca, vehicle-2-crt, vehicle-2-key]

  vehicle-3:
    <<: *fleet
    command: ["vehicle", "--config", "/scenario.toml", "--fleet", "compose", "--id", "3",
              "--cert", "/run/secrets/vehicle-3-crt", "--key", "/run/secrets/vehicle-3-key",
              "--ca", "/run/secrets/ca"]
    secrets: [ca, vehicle-3-crt, vehicle-3-key]

  vehicle-4:
    <<: *fleet
    command: ["vehicle", "--config", "/scenario.toml", "--fleet", "compose", "--id", "4",
              "--cert", "/run/secrets/vehicle-4-crt", "--key", "/run/secrets/vehicle-4-key",
              "--ca", "/run/secrets/ca"]
    secrets: [ca, vehicle-4-crt, vehicle-4-key]

  vehicle-5:
    <<: *fleet
    command: ["vehicle", "--config", "/scenario.toml", "--fleet", "compose", "--id", "5",
              "--cert", "/run/secrets/vehicle-5-crt", "--key", "/run/secrets/vehicle-5-key",
              "--ca", "/run/secrets/ca"]
    secrets: [ca, vehicle-5-crt, vehicle-5-key]
