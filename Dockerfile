# The wbumi image the cluster recipes (docs/cluster/) run: the release binary and the
# repository's shipped files (robot model, scenarios, checkpoints, vendored policies) at
# /opt/wbumi, where the binary looks for them; git, so results record the commit.
#   docker build -t wbumi:latest .
#   docker run --rm -v "$PWD/out:/results" wbumi:latest wbumi bench --suite ci --out /results/ci
FROM rust:1.95-bookworm AS build
WORKDIR /opt/wbumi
COPY . .
RUN cargo build --release --locked --bin wbumi \
 && install -m 0755 target/release/wbumi /usr/local/bin/wbumi \
 && rm -rf target

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends git ca-certificates \
 && rm -rf /var/lib/apt/lists/* \
 && git config --system --add safe.directory /opt/wbumi
COPY --from=build /opt/wbumi /opt/wbumi
COPY --from=build /usr/local/bin/wbumi /usr/local/bin/wbumi
WORKDIR /opt/wbumi
CMD ["wbumi", "--help"]
