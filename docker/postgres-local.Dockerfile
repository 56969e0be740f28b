# syntax=docker/dockerfile:1
# A PostgreSQL image built from Debian's packages, for hosts that cannot pull the official
# `postgres` image (docker/build-here.sh uses it; set BLENDAGGER_POSTGRES_IMAGE to its tag). It
# honours the official image's POSTGRES_USER, POSTGRES_DB and POSTGRES_PASSWORD_FILE on first
# start, keeps its data in /var/lib/postgresql/data, and has pg_isready for the health check.
ARG BASE=debian:bookworm-slim
FROM ${BASE}
RUN apt-get update \
    && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends postgresql \
    && rm -rf /var/lib/apt/lists/*
ENV PATH=/usr/lib/postgresql/15/bin:$PATH PGDATA=/var/lib/postgresql/data
COPY docker/postgres-entrypoint.sh /usr/local/bin/postgres-entrypoint.sh
RUN mkdir -p "$PGDATA" /run/postgresql && chown -R postgres:postgres "$PGDATA" /run/postgresql
USER postgres
VOLUME /var/lib/postgresql/data
EXPOSE 5432
ENTRYPOINT ["/usr/local/bin/postgres-entrypoint.sh"]
