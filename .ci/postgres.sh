#!/usr/bin/env bash
# A throw-away PostgreSQL cluster on loopback for the store tests:
#   eval "$(.ci/postgres.sh start DIR)"   # exports CROWDSKILL_TEST_POSTGRES
#   .ci/postgres.sh stop DIR
# initdb and postgres refuse to run as root: as root they run as the postgres user.
set -euo pipefail
cmd=$1; dir=$2
bin=$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -1)
[ -n "$bin" ] || { echo "no PostgreSQL under /usr/lib/postgresql" >&2; exit 1; }
as=(); [ "$(id -u)" -ne 0 ] || as=(runuser -u postgres --)
case $cmd in
start)
  port=${PGPORT_TEST:-$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}
  mkdir -p "$dir"; [ "$(id -u)" -ne 0 ] || chown postgres "$dir"
  "${as[@]}" "$bin/initdb" -D "$dir/data" -U crowdskill --auth=trust -E UTF8 >"$dir/initdb.log"
  "${as[@]}" "$bin/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w \
    -o "-c listen_addresses=127.0.0.1 -p $port -k $dir -c fsync=on" start >/dev/null
  "${as[@]}" "$bin/createdb" -h 127.0.0.1 -p "$port" -U crowdskill crowdskill
  echo "export CROWDSKILL_TEST_POSTGRES=postgresql://crowdskill@127.0.0.1:$port/crowdskill"
  ;;
stop)
  "${as[@]}" "$bin/pg_ctl" -D "$dir/data" -m fast -w stop >/dev/null || true
  ;;
esac
