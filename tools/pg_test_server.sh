#!/usr/bin/env bash
# A throwaway PostgreSQL server for the test suite (issue 8: the storage and export suite runs against
# a real PostgreSQL as well as SQLite).
#
#   tools/pg_test_server.sh install   # Debian's `postgresql` where the server binaries are missing (root)
#   tools/pg_test_server.sh start     # init + start a cluster in a temp dir; prints the SQLAlchemy URL
#   tools/pg_test_server.sh url       # prints the URL of the running cluster (exit 1 if none)
#   tools/pg_test_server.sh stop      # stops it and deletes its directory
#
# The cluster lives in $TELETHERM_PG_DIR (default /tmp/teletherm-pg-<uid>), listens on 127.0.0.1 only
# on a free port, trusts local connections (it holds nothing but test data), and runs with fsync off
# (a crash of a test cluster loses nothing anyone wants). PostgreSQL refuses to run as root, so when
# this script runs as root the server runs as the `postgres` system user (or `nobody`).
# `start` is idempotent: a running cluster is reused and its URL printed again.
set -euo pipefail

PG_DIR="${TELETHERM_PG_DIR:-/tmp/teletherm-pg-$(id -u)}"
PG_USER_DB="teletherm"

log() { echo "pg_test_server: $*" >&2; }

find_bindir() {
  local d
  if command -v pg_config >/dev/null 2>&1; then
    d="$(pg_config --bindir 2>/dev/null || true)"
    if [ -x "$d/pg_ctl" ] && [ -x "$d/initdb" ]; then echo "$d"; return 0; fi
  fi
  for d in $(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V -r) /usr/local/bin /usr/bin; do
    if [ -x "$d/pg_ctl" ] && [ -x "$d/initdb" ] && [ -x "$d/postgres" ]; then echo "$d"; return 0; fi
  done
  return 1
}

do_install() {
  if find_bindir >/dev/null; then return 0; fi
  if [ "$(id -u)" != 0 ]; then
    log "PostgreSQL server binaries are missing and this is not root: cannot install postgresql"
    return 1
  fi
  log "installing Debian's postgresql for the PostgreSQL storage tests"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >/dev/null
  apt-get install -y -qq postgresql >/dev/null
  find_bindir >/dev/null
}

# Run a command as the cluster's owner (not root).
as_owner() {
  if [ "$(id -u)" = 0 ]; then
    runuser -u "$OWNER" -- "$@"
  else
    "$@"
  fi
}

pick_owner() {
  if [ "$(id -u)" != 0 ]; then OWNER="$(id -un)"
  elif getent passwd postgres >/dev/null; then OWNER=postgres
  else OWNER=nobody
  fi
}

free_port() {
  # Bind port 0 on loopback and let the kernel choose; tiny race, acceptable for a test cluster.
  python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

url_of() { echo "postgresql+psycopg://${PG_USER_DB}@127.0.0.1:$1/${PG_USER_DB}"; }

is_running() {
  [ -f "$PG_DIR/port" ] && [ -f "$PG_DIR/data/postmaster.pid" ] || return 1
  local bindir; bindir="$(find_bindir)" || return 1
  as_owner "$bindir/pg_ctl" -D "$PG_DIR/data" status >/dev/null 2>&1
}

do_start() {
  pick_owner
  local bindir
  if ! bindir="$(find_bindir)"; then
    log "no PostgreSQL server binaries (run '$0 install' as root, or apt-get install postgresql)"
    return 1
  fi
  if is_running; then url_of "$(cat "$PG_DIR/port")"; return 0; fi
  rm -rf "$PG_DIR"
  mkdir -p "$PG_DIR"
  chmod 700 "$PG_DIR"
  [ "$(id -u)" = 0 ] && chown "$OWNER" "$PG_DIR"
  as_owner "$bindir/initdb" -D "$PG_DIR/data" -U "$PG_USER_DB" --auth=trust -E UTF8 \
    --locale=C.UTF-8 >"$PG_DIR/initdb.log" 2>&1 \
    || as_owner "$bindir/initdb" -D "$PG_DIR/data" -U "$PG_USER_DB" --auth=trust -E UTF8 \
      >"$PG_DIR/initdb.log" 2>&1 \
    || { log "initdb failed:"; cat "$PG_DIR/initdb.log" >&2; return 1; }
  local port; port="$(free_port)"
  echo "$port" >"$PG_DIR/port"
  as_owner "$bindir/pg_ctl" -D "$PG_DIR/data" -l "$PG_DIR/server.log" -w -t 60 \
    -o "-c listen_addresses=127.0.0.1 -p $port -k $PG_DIR -c fsync=off -c synchronous_commit=off \
-c full_page_writes=off -c max_connections=100 -c shared_buffers=32MB" start >/dev/null \
    || { log "the server did not start:"; tail -n 20 "$PG_DIR/server.log" >&2; return 1; }
  as_owner "$bindir/createdb" -h 127.0.0.1 -p "$port" -U "$PG_USER_DB" "$PG_USER_DB" 2>/dev/null || true
  url_of "$port"
}

do_stop() {
  pick_owner
  local bindir
  if [ -d "$PG_DIR/data" ] && bindir="$(find_bindir)"; then
    as_owner "$bindir/pg_ctl" -D "$PG_DIR/data" -m immediate -w stop >/dev/null 2>&1 || true
  fi
  rm -rf "$PG_DIR"
}

pick_owner
case "${1:-}" in
  install) do_install ;;
  start) do_start ;;
  url) is_running && url_of "$(cat "$PG_DIR/port")" ;;
  stop) do_stop ;;
  *) echo "usage: $0 install|start|url|stop" >&2; exit 2 ;;
esac
