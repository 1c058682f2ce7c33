# Multi-stage image: build h2r in the Rust image, ship the binary on a slim Debian.
#   docker build -f deploy/Dockerfile -t h2r .
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin h2r

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home /data h2r && mkdir -p /data && chown h2r /data
COPY --from=build /src/target/release/h2r /usr/local/bin/h2r
USER h2r
VOLUME /data
EXPOSE 50051 9100
ENTRYPOINT ["h2r"]
CMD ["coordinator", "--listen", "0.0.0.0:50051", "--data", "/data", "--metrics", "0.0.0.0:9100"]
