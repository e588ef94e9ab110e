# nginx from Debian's packages (no registry needed beyond the base image that
# deploy/docker/make-base-images.sh makes).
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
RUN apt-get update && apt-get install -y --no-install-recommends nginx-light \
    && rm -rf /var/lib/apt/lists/* && rm -f /etc/nginx/sites-enabled/default
COPY nginx.conf nginx-tls.conf upstreams.conf proxy-http.conf proxy-grpc.conf /etc/nginx/
EXPOSE 8080 50051
CMD ["nginx", "-g", "daemon off;"]
