name: fefarm
x-note: "docker compose up --scale worker=8"
services:
  router:
    image: "eclipse/zenoh:1.10.2"
    command: ["-c", "/etc/zenoh/router.json5", "--rest-http-port", "8000",
              "--adminspace-permissions", "r"]
    volumes:
      - "./zenoh/router.json5:/etc/zenoh/router.json5:ro"
    ports:
      - "7447:7447"
    healthcheck:
      test: ["CMD", "wget", "-qO-", "http://localhost:8000/@/local/router"]
      interval: 5s
      timeout: 3s
      retries: 12
      start_period: 5s
    restart: unless-stopped

  surrogate:
    build: {context: "..", dockerfile: docker/Dockerfile}
    image: "fefarm:0.1.0"
    command: ["surrogate", "--connect", "tcp/router:7447", "--db", "/data/surrogate.sqlite"]
    volumes:
      - "surrogate-db:/data"
    depends_on:
      router: {condition: service_healthy}
    healthcheck:
      test:
        - CMD-SHELL
        - 'fefarm status --connect tcp/router:7447 --require surrogate --host "$$HOSTNAME"'
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 20s
    stop_grace_period: 30s
    restart: unless-stopped

  worker:
    build: {context: "..", dockerfile: docker/Dockerfile}
    image: "fefarm:0.1.0"
    command: ["worker", "--connect", "tcp/router:7447"]
    depends_on:
      router: {condition: service_healthy}
      surrogate: {condition: service_started}
    healthcheck:
      test:
        - CMD-SHELL
        - 'fefarm status --connect tcp/router:7447 --require worker --host "$$HOSTNAME"'
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 30s
    stop_grace_period: 60s
    restart: unless-stopped

  coordinator:
    build: {context: "..", dockerfile: docker/Dockerfile}
    image: "fefarm:0.1.0"
    command: ["coordinator", "--connect", "tcp/router:7447"]
    volumes:
      - "results:/data"
    depends_on:
      router: {condition: service_healthy}
      surrogate: {condition: service_healthy}
    healthcheck:
      test:
        - CMD-SHELL
        - 'fefarm status --connect tcp/router:7447 --require coordinator --host "$$HOSTNAME"'
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 20s
    stop_grace_period: 60s
    restart: unless-stopped

volumes:
  surrogate-db: {}
  results: {}
