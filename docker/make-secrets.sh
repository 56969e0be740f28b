#!/bin/sh
# Writes random secrets for docker/compose.yaml into docker/secrets/ (kept out of git), once:
# existing files are left as they are, so restarting the lab keeps its tokens and database.
set -eu
cd "$(dirname "$0")"
mkdir -p secrets
chmod 700 secrets
rand() { python3 -c 'import secrets; print(secrets.token_urlsafe(32))'; }
# The files are bind-mounted into the containers, whose user (uid 1000) must read them; the
# folder (0700) keeps them from other users of the host.
umask 022
[ -s secrets/staff_token ] || rand > secrets/staff_token
[ -s secrets/worker_api_key ] || rand > secrets/worker_api_key
[ -s secrets/db_password ] || rand > secrets/db_password
if [ ! -s secrets/db_url ]; then
  printf 'postgresql+psycopg://blendagger:%s@postgres:5432/blendagger\n' "$(cat secrets/db_password)" > secrets/db_url
fi
echo "secrets in $(pwd)/secrets (staff token: secrets/staff_token)"
