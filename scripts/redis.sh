#!/usr/bin/env bash
# Make sure a Redis server answers on 127.0.0.1:6379: use the running one, else start
# Debian's redis-server (installing it when missing). Prints "up" or exits non-zero.
set -euo pipefail
ping() { (exec 3<>/dev/tcp/127.0.0.1/6379 && printf 'PING\r\n' >&3 && timeout 2 head -c 5 <&3 | grep -q PONG) 2>/dev/null; }
if ping; then echo "redis: already up on 127.0.0.1:6379"; exit 0; fi
if ! command -v redis-server >/dev/null; then
  if [ "${HIGHWAYLLM_NO_INSTALL:-0}" = 1 ]; then echo "redis: not installed" >&2; exit 1; fi
  echo "redis: installing Debian's redis-server"
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq redis-server) >/dev/null
fi
mkdir -p /tmp/highwayllm-redis
redis-server --daemonize yes --bind 127.0.0.1 --port 6379 --save "" --appendonly no \
  --dir /tmp/highwayllm-redis --logfile /tmp/highwayllm-redis/redis.log
for _ in $(seq 50); do ping && { echo "redis: started on 127.0.0.1:6379"; exit 0; }; sleep 0.1; done
echo "redis: failed to start (see /tmp/highwayllm-redis/redis.log)" >&2; exit 1
