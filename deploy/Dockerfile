# Spout server image. Build from the repository root:
#   docker build -f deploy/Dockerfile -t spout .
#   docker run --stop-timeout 30 -p 127.0.0.1:8080:8080 -v spout-data:/var/lib/spout spout
# The build targets x86-64-v3 (AVX2, FMA; .cargo/config.toml); for an older
# CPU build with --build-arg TARGET_CPU=x86-64.
# See deploy/README.md.

# --- build stage: the whole workspace, release profile -----------------------
FROM rust:1.95-bookworm AS build
ARG TARGET_CPU=x86-64-v3
WORKDIR /src
COPY . .
RUN RUSTFLAGS="-C target-cpu=${TARGET_CPU}" cargo build --release --locked -p spout-server -p spout \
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
# SIGTERM re-queues running jobs and exits cleanly: the server waits up to
# SPOUT_SHUTDOWN_GRACE (10 s) for its solvers, then up to 5 s for open
# connections, so give `docker stop` more than its default 10 s before
# SIGKILL (`docker run --stop-timeout 30`, or `docker stop -t 30`). A kill
# loses nothing (the next start re-queues the jobs) but is not a clean exit.
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/spout-server"]
