#!/usr/bin/env bash
# `load` against N cluster nodes (or one plain server, SINGLE=1) on this machine's NATS and
# PostgreSQL, with the load generator beside them; optionally SIGKILL of the last node after
# KILL_AT seconds, timing until the survivors hold all 64 partitions. Prints the time to
# resume, the consumer lag (all nodes, every 2 s after it), the load report and each node's
# cluster counters. Each run has its own database and cluster name.
#
#   [SINGLE=1] benches/cluster_load.sh BINARY NODES VEHICLES RATE BATCH DURATION_S [KILL_AT_S]
#   benches/cluster_load.sh target/release/ugv-fdi 3 1000 100 10 20
#   benches/cluster_load.sh target/release/ugv-fdi 3 1000 20 10 24 8
set -euo pipefail

bin=$(realpath "$1")
nodes=$2 vehicles=$3 rate=$4 batch=$5 duration=$6 kill_at=${7:-}
name=load$RANDOM
db=postgres://postgres@127.0.0.1:5432/$name
psql -q -h 127.0.0.1 -U postgres -c "CREATE DATABASE $name" >/dev/null
pids=()
servers=()
cleanup() {
  kill "${pids[@]}" 2>/dev/null || true
  wait 2>/dev/null || true
  psql -q -h 127.0.0.1 -U postgres -c "DROP DATABASE IF EXISTS $name" >/dev/null 2>&1 || true
}
trap cleanup EXIT
for i in $(seq 1 "$nodes"); do
  cluster=()
  [[ ${SINGLE:-} == 1 ]] || cluster=(--cluster nats://127.0.0.1:4222 --node-id "n$i" --cluster-name "$name")
  RUST_LOG=warn "$bin" serve --bind "127.0.0.1:1810$i" --db "$db" "${cluster[@]}" >"/tmp/$name-n$i.log" 2>&1 &
  pids+=($!)
  servers+=(--server "http://127.0.0.1:1810$i")
done
sleep 4
"$bin" load "${servers[@]}" --vehicles "$vehicles" --rate "$rate" --batch "$batch" --binary \
  --duration "$duration" >"/tmp/$name-load.txt" 2>&1 &
load=$!

owned() {  # partitions the first N-1 nodes hold, and whether each holds what it should
  local sum=0 held=1 i h
  for i in $(seq 1 $((nodes - 1))); do
    h=$(curl -s "127.0.0.1:1810$i/healthz")
    sum=$((sum + $(jq -r .cluster.partitions_owned <<<"$h")))
    [[ $(jq -r .cluster.leases_held <<<"$h") == true ]] || held=0
  done
  echo "$sum $held"
}

if [[ -n $kill_at ]]; then
  sleep "$kill_at"
  t0=$(date +%s.%N)
  kill -9 "${pids[$((nodes - 1))]}"
  until [[ $(owned) == "64 1" ]]; do sleep 0.05; done
  printf "kill -> 64 partitions held by the survivors: %.2f s\n" "$(echo "$(date +%s.%N) - $t0" | bc)"
fi
lags=()
if [[ ${SINGLE:-} != 1 ]]; then
  for _ in 1 2 3 4 5 6; do
    sleep 2
    lag=0
    for i in $(seq 1 "$nodes"); do
      m=$(curl -s --max-time 1 "127.0.0.1:1810$i/metrics" | awk '/^ugv_fdi_cluster_consumer_lag/ {print $2}' || true)
      lag=$((lag + ${m:-0}))
    done
    lags+=("$lag")
  done
  echo "consumer lag every 2 s (messages, all nodes): ${lags[*]}"
fi
wait "$load"
cat "/tmp/$name-load.txt"
if [[ ${SINGLE:-} != 1 ]]; then
  for i in $(seq 1 "$nodes"); do
    curl -s --max-time 1 "127.0.0.1:1810$i/metrics" | grep -E '^ugv_fdi_cluster_(handoffs|vehicles_restored|cold_starts|publish_conflicts)' | tr '\n' ' ' || true
    echo
  done
fi
