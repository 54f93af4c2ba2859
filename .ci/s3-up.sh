#!/usr/bin/env bash
# An S3-compatible server on 127.0.0.1 for the S3-remote test: moto's standalone server (PyPI,
# in a virtual environment under DIR), with one bucket, `make-paper-test`. Takes the first free
# port from 7089 on and prints the endpoint URL; the server's pid is in DIR/moto.pid.
#   endpoint=$(.ci/s3-up.sh DIR)
set -euo pipefail
root=$1
mkdir -p "$root"
if [ ! -x "$root/venv/bin/moto_server" ]; then
  python3 -m venv "$root/venv"
  "$root/venv/bin/pip" install --quiet --disable-pip-version-check 'moto[server]' >&2
fi
for port in $(seq 7089 7189); do
  if curl -s -o /dev/null "http://127.0.0.1:$port/"; then
    continue
  fi
  nohup "$root/venv/bin/moto_server" -H 127.0.0.1 -p "$port" >"$root/moto.log" 2>&1 &
  echo $! >"$root/moto.pid"
  for _ in $(seq 100); do
    if curl -s -o /dev/null "http://127.0.0.1:$port/"; then
      curl -s -f -X PUT "http://127.0.0.1:$port/make-paper-test" >/dev/null
      echo "http://127.0.0.1:$port"
      exit 0
    fi
    sleep 0.1
  done
  kill "$(cat "$root/moto.pid")" 2>/dev/null || true
done
echo "the S3 server did not start on any port from 7089 to 7189 (see $root/moto.log)" >&2
exit 1
