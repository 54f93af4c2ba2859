#!/usr/bin/env bash
# Serves DIR/www read-only over HTTP on 127.0.0.1 with nginx (Debian's package), for the
# HTTP-remote tests: a store published on a plain web server. Takes the first free port from
# 8089 on and prints the server's URL. The same directory is served over HTTPS on the port
# 1000 above it, with a certificate from a throwaway authority: its URL is in DIR/https-url,
# the authority's certificate (for SSL_CERT_FILE) in DIR/ca.pem.
#   url=$(.ci/http-up.sh DIR)
set -euo pipefail
root=$1
mkdir -p "$root/www"
# mktemp -d makes the directory private; nginx's workers run as www-data.
chmod 755 "$root" "$root/www"
openssl req -x509 -newkey rsa:2048 -nodes -keyout "$root/ca.key" -out "$root/ca.pem" -days 7 \
  -subj "/CN=make-paper test authority" 2>/dev/null
openssl req -newkey rsa:2048 -nodes -keyout "$root/server.key" -out "$root/server.csr" -subj "/CN=127.0.0.1" 2>/dev/null
printf 'subjectAltName=IP:127.0.0.1\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth\n' >"$root/server.ext"
openssl x509 -req -in "$root/server.csr" -CA "$root/ca.pem" -CAkey "$root/ca.key" -CAcreateserial \
  -out "$root/server.pem" -days 7 -extfile "$root/server.ext" 2>/dev/null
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
  server {
    listen 127.0.0.1:$((port + 1000)) ssl;
    ssl_certificate $root/server.pem;
    ssl_certificate_key $root/server.key;
    root $root/www;
    autoindex off;
  }
}
CONF
  if nginx -c "$root/nginx.conf" -p "$root" 2>/dev/null; then
    for _ in $(seq 50); do
      if curl -s -o /dev/null "http://127.0.0.1:$port/" &&
        curl -s -o /dev/null --cacert "$root/ca.pem" "https://127.0.0.1:$((port + 1000))/"; then
        echo "https://127.0.0.1:$((port + 1000))" >"$root/https-url"
        echo "http://127.0.0.1:$port"
        exit 0
      fi
      sleep 0.1
    done
  fi
done
echo "nginx did not start on any port from 8089 to 8189 (see $root/error.log)" >&2
exit 1
