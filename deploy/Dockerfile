# Spout server image. Build from the repository root:
#   docker build -f deploy/Dockerfile -t spout .
#   docker run -p 8080:8080 -v spout-data:/var/lib/spout spout
# See deploy/README.md.

# --- build stage: the whole workspace, release profile -----------------------
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p spout-server -p spout \
 && strip target/release/spout-server target/release/spout

# --- runtime stage: two binaries, an unprivileged user, one volume -----------
FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/spout --create-home spout
COPY --from=build /src/target/release/spout-server /usr/local/bin/spout-server
COPY --from=build /src/target/release/spout /usr/local/bin/spout
COPY --from=build /src/examples /usr/share/spout/examples
# Inside a container the server must listen beyond loopback to be reachable
# through the published port; everything else keeps the server's defaults.
ENV SPOUT_ADDR=0.0.0.0:8080 \
    SPOUT_DB=/var/lib/spout/spout.db \
    SPOUT_DATA_DIR=/var/lib/spout/data \
    SPOUT_WORKERS=1 \
    RUST_LOG=info,sqlx=warn
USER spout
WORKDIR /var/lib/spout
VOLUME ["/var/lib/spout"]
EXPOSE 8080
# SIGTERM re-queues running jobs and exits cleanly (docker stop's default).
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/spout-server"]
