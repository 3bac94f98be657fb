# teletherm with Docker Compose (run from the repository root; see docs/deployment.md).
#
#   docker compose -f docker/compose.yaml up                        # server on the simulator
#   docker compose -f docker/compose.yaml --profile hardware up teletherm-hw   # on serial boards
#   docker compose -f docker/compose.yaml --profile postgres up teletherm-pg   # shared PostgreSQL store
#
# Every service publishes the console on the host's loopback only (127.0.0.1:8000): put a TLS reverse
# proxy in front before opening it to a network. The experimenter token is TELETHERM_TOKEN (from the
# environment or an .env file); when unset the server generates one in the data volume and prints it
# with a login URL (`docker compose logs teletherm`).

name: teletherm

x-teletherm: &teletherm
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: teletherm:latest
  restart: unless-stopped
  environment:
    TELETHERM_TOKEN: ${TELETHERM_TOKEN:-}
    TELETHERM_DATA_DIR: /data
  read_only: true
  tmpfs:
    - /tmp
  security_opt:
    - no-new-privileges:true
  cap_drop:
    - ALL
  # The server puts both sides in the safe state on SIGTERM; give it time to do so.
  stop_signal: SIGTERM
  stop_grace_period: 10s

services:
  # The server on the simulator (the default: no hardware needed).
  teletherm:
    <<: *teletherm
    command: ["serve", "--host", "0.0.0.0", "--port", "8000"]
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - teletherm-data:/data

  # The server on the two Peltier boards, passed through from the host. Set the device paths with
  # TELETHERM_MASTER_DEVICE / TELETHERM_SLAVE_DEVICE (stable names under /dev/serial/by-id/ are best).
  teletherm-hw:
    <<: *teletherm
    profiles: ["hardware"]
    command:
      - serve
      - --host
      - 0.0.0.0
      - --port
      - "8000"
      - --master-port
      - /dev/teletherm-master
      - --slave-port
      - /dev/teletherm-slave
    devices:
      - "${TELETHERM_MASTER_DEVICE:-/dev/ttyACM0}:/dev/teletherm-master"
      - "${TELETHERM_SLAVE_DEVICE:-/dev/ttyACM1}:/dev/teletherm-slave"
    group_add:
      - dialout
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - teletherm-data:/data

  # PostgreSQL as the shared store of a multi-station lab.
  postgres:
    image: postgres:15-bookworm
    profiles: ["postgres"]
    restart: unless-stopped
    environment:
      POSTGRES_USER: teletherm
      POSTGRES_DB: teletherm
      POSTGRES_PASSWORD: ${TELETHERM_PG_PASSWORD:-teletherm}
    volumes:
      - teletherm-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U teletherm -d teletherm"]
      interval: 5s
      timeout: 3s
      retries: 10

  # The server on the simulator, storing into the postgres service.
  teletherm-pg:
    <<: *teletherm
    profiles: ["postgres"]
    command: ["serve", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      TELETHERM_TOKEN: ${TELETHERM_TOKEN:-}
      TELETHERM_DATA_DIR: /data
      TELETHERM_DB: postgresql+psycopg://teletherm:${TELETHERM_PG_PASSWORD:-teletherm}@postgres:5432/teletherm
    depends_on:
      postgres:
        condition: service_healthy
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - teletherm-data:/data

volumes:
  teletherm-data:
  teletherm-pg:
