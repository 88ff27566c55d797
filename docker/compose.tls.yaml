x-note: >-
  TLS + mutual TLS + role ACL overlay: docker compose -f compose.yaml -f compose.tls.yaml up.
  Certificates first: scripts/make-certs docker/certs router -- surrogate coordinator worker client
services:
  router:
    command: ["-c", "/etc/zenoh/router.json5", "--rest-http-port", "8000",
              "--adminspace-permissions", "r"]
    volumes:
      - "./zenoh/router-tls.json5:/etc/zenoh/router.json5:ro"
      - "./certs:/etc/zenoh/certs:ro"

  surrogate:
    command: ["surrogate", "--connect", "tls/router:7447", "--db", "/data/surrogate.sqlite"]
    environment: {FEFARM_SECURITY: /etc/fefarm/security.toml}
    volumes:
      - "surrogate-db:/data"
      - "./certs:/etc/fefarm/certs:ro"
      - "./security/surrogate.toml:/etc/fefarm/security.toml:ro"
    healthcheck:
      test:
        - CMD-SHELL
        - 'fefarm status --connect tls/router:7447 --require surrogate --host "$$HOSTNAME"'

  worker:
    command: ["worker", "--connect", "tls/router:7447"]
    environment: {FEFARM_SECURITY: /etc/fefarm/security.toml}
    volumes:
      - "./certs:/etc/fefarm/certs:ro"
      - "./security/worker.toml:/etc/fefarm/security.toml:ro"
    healthcheck:
      test:
        - CMD-SHELL
        - 'fefarm status --connect tls/router:7447 --require worker --host "$$HOSTNAME"'

  coordinator:
    command: ["coordinator", "--connect", "tls/router:7447"]
    environment: {FEFARM_SECURITY: /etc/fefarm/security.toml}
    volumes:
      - "results:/data"
      - "./certs:/etc/fefarm/certs:ro"
      - "./security/coordinator.toml:/etc/fefarm/security.toml:ro"
    healthcheck:
      test:
        - CMD-SHELL
        - 'fefarm status --connect tls/router:7447 --require coordinator --host "$$HOSTNAME"'
