#!/bin/sh
# First start: initdb, a password-protected role and database from POSTGRES_USER, POSTGRES_DB and
# POSTGRES_PASSWORD_FILE (as the official image does); every start: listen on all addresses.
set -eu
: "${POSTGRES_USER:=postgres}" "${POSTGRES_DB:=$POSTGRES_USER}"
if [ ! -s "$PGDATA/PG_VERSION" ]; then
  password="$(cat "${POSTGRES_PASSWORD_FILE:?set POSTGRES_PASSWORD_FILE}")"
  pwfile="$(mktemp)"
  printf '%s\n' "$password" > "$pwfile"
  # UTF-8, as the official image: a SQL_ASCII database makes psycopg return bytes for text.
  initdb -D "$PGDATA" -U "$POSTGRES_USER" --pwfile="$pwfile" --encoding=UTF8 --locale=C.UTF-8 \
    --auth-local=trust --auth-host=scram-sha-256 >/dev/null
  rm -f "$pwfile"
  printf "host all all 0.0.0.0/0 scram-sha-256\nhost all all ::/0 scram-sha-256\n" >> "$PGDATA/pg_hba.conf"
  if [ "$POSTGRES_DB" != "postgres" ]; then
    postgres -D "$PGDATA" -c listen_addresses='' -k /run/postgresql &
    pid=$!
    until pg_isready -h /run/postgresql -q; do sleep 0.2; done
    createdb -h /run/postgresql -U "$POSTGRES_USER" "$POSTGRES_DB"
    kill "$pid"; wait "$pid" || true
  fi
fi
exec postgres -D "$PGDATA" -c listen_addresses='*' -k /run/postgresql
