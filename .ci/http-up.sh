#!/usr/bin/env bash
# Serves DIR/www read-only over HTTP on 127.0.0.1 with nginx (Debian's package), for the
# HTTP-remote test: a store published on a plain web server. Takes the first free port from
# 8089 on and prints the server's URL.
#   url=$(.ci/http-up.sh DIR)
set -euo pipefail
root=$1
mkdir -p "$root/www"
# mktemp -d makes the directory private; nginx's workers run as www-data.
chmod 755 "$root" "$root/www"
for port in $(seq 8089 8189); do
  cat > "$root/nginx.conf" <<CONF
daemon on;
pid $root/nginx.pid;
error_log $root/error.log;
worker_processes 1;
events { worker_connections 64; }
http {
  access_log off;
  default_type application/octet-stream;
  server {
    listen 127.0.0.1:$port;
    root $root/www;
    autoindex off;
  }
}
CONF
  if nginx -c "$root/nginx.conf" -p "$root" 2>/dev/null; then
    for _ in $(seq 50); do
      if curl -s -o /dev/null "http://127.0.0.1:$port/"; then
        echo "http://127.0.0.1:$port"
        exit 0
      fi
      sleep 0.1
    done
  fi
done
echo "nginx did not start on any port from 8089 to 8189 (see $root/error.log)" >&2
exit 1
