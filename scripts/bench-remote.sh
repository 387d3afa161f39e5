#!/usr/bin/env bash
# The policy on another host across a real network link. Two network namespaces joined by a
# veth pair (198.18.0.1 rig, 198.18.0.2 policy host: the benchmarking range); the rig side
# runs hub, world (wall-clock pace) and supervisor, the policy side runs the policy as a
# client of the rig's hub. The encoder runs beside the sensor, on the rig (placement `rig`,
# the README's recipe: the 2.2 KB frames at 100 Hz stay on the rig, the 80-byte features
# cross at 10 Hz), or on the policy host with the policy: both clients of the rig's hub
# (placement `remote`, for comparison: the frame crosses out, its features back and out again),
# or both clients of a hub of the policy host's own chained to the rig's (placement `chain`,
# `blindswitch hub --chain`: their traffic stays on that host). The link's impairments: packet loss is the kernel's (iptables
# statistic, on both ends: real drops, real TCP retransmissions); delay is added by
# scripts/delay-relay.py on the rig end (DELAY_MS each way), because these machines' kernel
# has no netem qdisc. Where netem exists, NETEM=1 uses `tc netem delay` instead of the relay. For each
# setting a short protocol runs through `eval --external` from the rig side; the table gives
# TactileFrame -> HandCommand latency (seen on the rig) beside its physical bound (a tick's
# frame must reach the policy and its command come back: two crossings, 2 x the one-way
# delay), ticks answered later than one tick, and the outcomes. Then the link drops for 2 s in the middle of a trial: the hand must hold
# and the trial end aborted with the reason.
#
#   sudo scripts/bench-remote.sh [BINARY]      (default target/release/blindswitch)
#   SETTINGS="2:0 10:0 30:0 2:1 10:1 30:1"     delay ms : loss % per setting (one way, each end)
#   PLACEMENTS="rig remote chain"               where the encoder runs, each setting in each:
#                                               rig (beside the skin), remote (with the policy,
#                                               both clients of the rig's hub), chain (with the
#                                               policy, both clients of a hub on the policy host
#                                               chained to the rig's: `hub --chain`)
#   DIRECT=1                                    no relay: the policy host dials the hub itself (delay 0
#                                               only: the loop's floor without the delay relay)
#   REPS=2                                      trials a setting and placement (the bottle at the centre)
#   TRANSPORTS="tcp tls"                        the link: an open bus on TCP, or mutual TLS with
#                                               the hub's access control (certificates made for the run);
#                                               `quic` adds the same certificates and control over QUIC
#                                               (UDP; the rig's own services stay on TLS), with a binary
#                                               built `--features quic`
#
# Needs root (ip netns, tc). Every namespace, link and process it makes, it removes (KEEP=1
# keeps its folder of logs, profiles and results).
set -euo pipefail
cd "$(dirname "$0")/.."
bin="$(realpath "${1:-target/release/blindswitch}")"
[ -x "$bin" ] || { echo "bench-remote: $bin is not built (cargo build --release -p blindswitch)" >&2; exit 1; }
[ "$(id -u)" -eq 0 ] || { echo "bench-remote: needs root for ip netns and tc" >&2; exit 1; }
if [ "${NETEM:-0}" != 1 ] && ! command -v iptables >/dev/null; then
  echo "bench-remote: needs iptables for the packet loss (Debian: apt-get install iptables)" >&2; exit 1
fi
settings="${SETTINGS:-2:0 10:0 30:0 2:1 10:1 30:1}"
placements="${PLACEMENTS:-rig remote chain}"
transports="${TRANSPORTS:-tcp tls}"
rig=bsrig$$ pol=bspol$$ vr=bsr$$ vp=bsp$$
work="$(mktemp -d)"
# The two namespaces are this script's own, linked to nothing else: the open bus the hub then
# has on 198.18.0.1 for `tcp` is allowed explicitly (a hub beyond loopback otherwise needs TLS).
export BS_INSECURE_OPEN_BUS=true
# The link of the runs that follow: the rig's profile, and where the policy host dials (the
# relay in front of the hub on 7448, or the hub itself with netem).
use_transport() {
  local proto=$1
  transport=$proto
  export BS_RIG="$work/rig-$proto.toml"
  dial=$proto/198.18.0.1:7448
  if [ "${NETEM:-0}" = 1 ] || [ "${DIRECT:-0}" = 1 ]; then dial=$proto/198.18.0.1:7447; fi
}

cleanup() {
  for ns in "$rig" "$pol"; do
    ip netns pids "$ns" 2>/dev/null | xargs -r kill 2>/dev/null || true
  done
  sleep 0.5
  for ns in "$rig" "$pol"; do
    ip netns pids "$ns" 2>/dev/null | xargs -r kill -9 2>/dev/null || true
    ip netns del "$ns" 2>/dev/null || true
  done
  if [ "${KEEP:-0}" = 1 ]; then echo "bench-remote: kept $work" >&2; else rm -rf "$work"; fi
}
trap cleanup EXIT

ip netns add "$rig"
ip netns add "$pol"
ip link add "$vr" type veth peer name "$vp"
ip link set "$vr" netns "$rig"
ip link set "$vp" netns "$pol"
ip -n "$rig" addr add 198.18.0.1/30 dev "$vr"
ip -n "$pol" addr add 198.18.0.2/30 dev "$vp"
for ns in "$rig" "$pol"; do ip -n "$ns" link set lo up; done
ip -n "$rig" link set "$vr" up
ip -n "$pol" link set "$vp" up

# The rig's profile: the sim rig in wall-clock pace, its hub on the link, over TCP or TLS.
for proto in tcp tls; do
  sed -e "s#tcp/127.0.0.1:7447#$proto/198.18.0.1:7447#g" -e 's/^pace = "lockstep"/pace = "wall"/' \
      -e "s#\"models/#\"$PWD/models/#" -e "s#\"results/#\"$work/results/#" -e "s#\"recordings#\"$work/recordings#" \
      deploy/rigs/sim.toml > "$work/rig-$proto.toml"
  grep -q 'pace = "wall"' "$work/rig-$proto.toml" || { echo "bench-remote: could not set the wall pace" >&2; exit 1; }
done
# On a secured bus every session is a client of the hub, which enforces the access table.
sed -i -e '/^listen = \["tcp\/127.0.0.1:0"\]/d' -e 's/^mode = "peer"/mode = "client"/' "$work/rig-tls.toml"
printf '\n[zenoh.tls]\ndir = "%s"\n' "$work/tls" >> "$work/rig-tls.toml"
# QUIC: the same secured rig, its hub listening on QUIC too (its port number, over UDP).
sed -e 's#^listen = \["tls/198.18.0.1:7447"\]#listen = ["tls/198.18.0.1:7447", "quic/198.18.0.1:7447"]#' \
    "$work/rig-tls.toml" > "$work/rig-quic.toml"
grep -q 'quic/198.18.0.1:7447' "$work/rig-quic.toml" || { echo "bench-remote: could not add the QUIC listener" >&2; exit 1; }
# One certificate per identity, the hub's naming the address the policy host dials.
"$bin" --rig "$work/rig-tls.toml" certs init --dir "$work/tls" --hub-host 198.18.0.1 > /dev/null
cat > "$work/protocol.toml" <<'P'
name = "remote"
seed = 3000
[limits]
trial_s = 30.0
[classify]
rest_speed_rad_s = 0.15
rest_hold_s = 1.0
rest_window_s = 3.0
observe_s = 5.0
[[set]]
name = "trained"
objects = ["trained-a"]
positions_m = [0.0]
repetitions = 2
P
# More trials a setting (REPS, default 2) for a steadier count of late ticks on a lossy link.
sed -i "s/^repetitions = 2/repetitions = ${REPS:-2}/" "$work/protocol.toml"
export BS_LOG=warn,zenoh=error

start_rig() {
  local i=$1 placement=$2 on_rig=(world supervisor) remote=(policy) connect=$dial
  if [ "$placement" = rig ]; then on_rig+=(encoder); else remote+=(encoder); fi
  ip netns exec "$rig" "$bin" --set "supervisor.db=\"$work/results/$i.sqlite\"" hub > "$work/hub-$i.log" 2>&1 &
  for s in "${on_rig[@]}"; do
    ip netns exec "$rig" "$bin" --set "supervisor.db=\"$work/results/$i.sqlite\"" service "$s" > "$work/$s-$i.log" 2>&1 &
  done
  if [ "$placement" = chain ]; then
    # A hub of the policy host's own, chained to the rig's (on TLS as the relay identity):
    # encoder and policy talk through it, and only the frames and the commands cross.
    connect=${dial%%/*}/127.0.0.1:7447
    ip netns exec "$pol" "$bin" --hub-listen "$connect" hub --chain "$dial" > "$work/relay-hub-$i.log" 2>&1 &
  fi
  for s in "${remote[@]}"; do
    ip netns exec "$pol" env BS_ZENOH_MODE=client BS_ZENOH_CONNECT="$connect" "$bin" service "$s" > "$work/$s-$i.log" 2>&1 &
  done
  for s in world supervisor encoder policy; do
    local tries=0
    until ip netns exec "$rig" "$bin" services --require "$s" >/dev/null 2>&1; do
      tries=$((tries + 1)); [ $tries -lt 60 ] || { echo "bench-remote: $s did not come up" >&2; cat "$work/$s-$i.log" >&2; exit 1; }
      sleep 0.5
    done
  done
}

stop_rig() {
  for ns in "$rig" "$pol"; do ip netns pids "$ns" | xargs -r kill 2>/dev/null || true; done
  sleep 1
}

relay_pid=
netem() {
  local delay=$1 loss=$2
  if [ "${NETEM:-0}" = 1 ]; then
    ip netns exec "$rig" tc qdisc replace dev "$vr" root netem delay "${delay}ms" loss "${loss}%"
    ip netns exec "$pol" tc qdisc replace dev "$vp" root netem delay "${delay}ms" loss "${loss}%"
    return
  fi
  local probability
  probability="$(python3 -c "print($loss / 100)")"
  for ns in "$rig" "$pol"; do
    ip netns exec "$ns" iptables -F INPUT
    if [ "$loss" != 0 ]; then
      ip netns exec "$ns" iptables -A INPUT ! -i lo -m statistic --mode random --probability "$probability" -j DROP
    fi
  done
  [ -n "$relay_pid" ] && kill "$relay_pid" 2>/dev/null && wait "$relay_pid" 2>/dev/null || true
  if [ "${DIRECT:-0}" = 1 ]; then
    [ "$delay" = 0 ] || { echo "bench-remote: DIRECT=1 adds no delay (settings 0:LOSS only)" >&2; exit 1; }
    return
  fi
  local udp=()
  [ "$transport" = quic ] && udp=(--udp)
  ip netns exec "$rig" python3 scripts/delay-relay.py "${udp[@]}" 198.18.0.1:7448 198.18.0.1:7447 "$delay" > "$work/relay.log" 2>&1 &
  relay_pid=$!
  sleep 0.5
}

outcomes() {
  ip netns exec "$rig" "$bin" results --json | python3 -c '
import json, sys
rows = json.load(sys.stdin)
print(" ".join(sorted(r["outcome"] + (" (" + r["reason"] + ")" if r["outcome"] == "aborted" else "") for r in rows)))'
}

mkdir -p "$work/results"
printf '%-5s %-8s %-9s %-6s %9s %10s %10s %12s  %s\n' "link" "encoder" "delay_ms" "loss" "bound_ms" "median_ms" "p99_ms" "late/ticks" "outcomes"
i=0
for transport in $transports; do
  use_transport "$transport"
  for setting in $settings; do
    delay=${setting%%:*} loss=${setting##*:}
    for placement in $placements; do
      i=$((i + 1))
      # Each run's link anew: stop_rig ends every process of the namespaces, the relay's too.
      netem "$delay" "$loss"
      start_rig "$i" "$placement"
      out="$(ip netns exec "$rig" "$bin" eval --external --protocol "$work/protocol.toml" 2>&1)" || { echo "$out" >&2; exit 1; }
      line="$(grep 'TactileFrame -> HandCommand latency' <<<"$out" || true)"
      median="$(sed -n 's/.*median \([0-9.]*\) ms.*/\1/p' <<<"$line")"
      p99="$(sed -n 's/.*p99 \([0-9.]*\) ms.*/\1/p' <<<"$line")"
      late="$(sed -n 's/.*later than one tick: \([0-9]*\).*/\1/p' <<<"$line")"
      ticks="$(sed -n 's/.*process, \([0-9]*\) ticks.*/\1/p' <<<"$line")"
      printf '%-5s %-8s %-9s %-6s %9s %10s %10s %12s  %s\n' "$transport" "$placement" "$delay" "$loss%" "$((2 * delay))" "${median:--}" "${p99:--}" "${late:--}/${ticks:--}" "$(outcomes)"
      stop_rig
    done
  done
done

# The link drops for 2 s in the middle of a trial.
i=$((i + 1))
use_transport tcp
netem "$([ "${DIRECT:-0}" = 1 ] && echo 0 || echo 2)" 0
start_rig "$i" rig
sed -e 's/^repetitions = .*/repetitions = 1/' "$work/protocol.toml" > "$work/drop.toml"
ip netns exec "$rig" "$bin" eval --external --protocol "$work/drop.toml" > "$work/drop.out" 2>&1 &
eval_pid=$!
ip netns exec "$rig" "$bin" topic echo hand/state --header-only > /dev/null 2>&1 &
# Wait for the trial to start, then cut the link for 2 s and watch the hand.
ip netns exec "$rig" timeout 20 "$bin" topic echo supervisor/events --count 2 > /dev/null 2>&1 || true
sleep 1
ip netns exec "$rig" timeout 3 "$bin" topic echo hand/state > "$work/during.jsonl" 2>/dev/null &
watch_pid=$!
ip -n "$pol" link set "$vp" down
sleep 2
ip -n "$pol" link set "$vp" up
wait "$watch_pid" || true
wait "$eval_pid" || true
python3 - "$work/during.jsonl" <<'P'
import json, sys
states = [json.loads(l) for l in open(sys.argv[1]) if l.startswith("{")]
if len(states) < 2:
    print("link drop: no hand states seen during the drop"); sys.exit(0)
first, last = states[0]["position_rad"], states[-1]["position_rad"]
moved = max(abs(a - b) for a, b in zip(first, last))
speed = max(max(abs(v) for v in s["velocity_rad_s"]) for s in states[len(states) // 2:])
print(f"link drop (2 s): {len(states)} hand states in 3 s, the hand moved {moved:.4f} rad over them, top joint speed in the second half {speed:.3f} rad/s")
P
echo "link drop: the trial's outcome: $(outcomes)"
