#!/usr/bin/env bash
# Hosts you can test on one machine: N network namespaces ("hosts", default 3), each with its
# own loopback and one interface eth0, joined by a bridge that lives in a namespace of its own
# (PREFIXsw), so nothing of it touches this machine's own network and its traffic stays
# inside the namespaces. Needs root (or CAP_NET_ADMIN) and iproute2.
#
#   tools/hosts.sh up PREFIX [N]     create PREFIX0 .. PREFIX<N-1> and PREFIXsw
#   tools/hosts.sh down PREFIX [N]   delete them (what exists of them; never fails)
#   tools/hosts.sh addr PREFIX I     print host I's address
#   tools/hosts.sh link PREFIX I up|down     take host I's link to the bridge down or up
#   tools/hosts.sh multicast PREFIX on|off [N]   let the bridge carry multicast or not
#   tools/hosts.sh delay PREFIX MS [N]  add MS ms of delay to every packet a host sends on
#                                       eth0 (tc netem; MS=0 removes it)
#
# Host I has address 10.231.0.<I+1>/24 on eth0 (its link to the bridge: PREFIXsw's p<I>).
# Run a command on host I with: ip netns exec PREFIX<I> COMMAND. PREFIX: 1-8 letters/digits.
set -euo pipefail

usage() { echo "usage: $0 up|down PREFIX [N] | addr PREFIX I | link PREFIX I up|down | multicast PREFIX on|off [N] | delay PREFIX MS [N]" >&2; exit 2; }
[ $# -ge 2 ] || usage
action=$1 prefix=$2
[[ $prefix =~ ^[A-Za-z0-9]{1,8}$ ]] || { echo "$0: PREFIX=$prefix is invalid: expected 1-8 letters or digits" >&2; exit 2; }
case $action in
  up|down) n=${3:-3} ;;
  addr|link) n=3 i=${3:-} ;;
  delay) ms=${3:-} n=${4:-3} ;;
  multicast) flood=${3:-} n=${4:-3}; [[ $flood =~ ^(on|off)$ ]] || usage ;;
  *) usage ;;
esac
[[ $n =~ ^[0-9]+$ ]] && [ "$n" -ge 1 ] && [ "$n" -le 200 ] || { echo "$0: N=$n is invalid: expected an integer in 1..200" >&2; exit 2; }
if [ -n "${i+x}" ]; then
  [[ $i =~ ^[0-9]+$ ]] && [ "$i" -le 199 ] || { echo "$0: I=$i is invalid: expected a host number in 0..199" >&2; exit 2; }
fi
if [ "$action" = delay ]; then
  [[ $ms =~ ^[0-9]+(\.[0-9]+)?$ ]] || { echo "$0: MS=$ms is invalid: expected a delay in ms, e.g. 0.2" >&2; exit 2; }
fi
sw="${prefix}sw"

addr() { echo "10.231.0.$(($1 + 1))"; }

down() {
  for ((i = 0; i < n; i++)); do ip netns del "$prefix$i" 2>/dev/null || true; done
  ip netns del "$sw" 2>/dev/null || true  # takes the bridge and the veth ends with it
}

up() {
  down
  trap 'down' ERR  # nothing half-made is left behind
  ip netns add "$sw"
  ip -n "$sw" link add br0 type bridge
  ip -n "$sw" link set br0 up
  for ((i = 0; i < n; i++)); do
    h="$prefix$i"
    ip netns add "$h"
    ip -n "$h" link set lo up
    # Made inside the namespaces: no interface ever appears in this machine's own.
    ip -n "$sw" link add "p$i" type veth peer name eth0 netns "$h"
    ip -n "$sw" link set "p$i" master br0 up
    ip -n "$h" addr add "$(addr "$i")/24" dev eth0
    ip -n "$h" link set eth0 up
    # DDS discovery multicast (239.255.0.1) goes out on eth0.
    ip -n "$h" route add 224.0.0.0/4 dev eth0
  done
  trap - ERR
}

link() {
  local h="$prefix$1"
  case ${2:-} in
    down) ip -n "$h" link set eth0 down ;;
    # Down dropped the routes through eth0: the connected one comes back, the multicast one not.
    up) ip -n "$h" link set eth0 up && ip -n "$h" route replace 224.0.0.0/4 dev eth0 ;;
    *) usage ;;
  esac
}

multicast() {
  # The bridge floods multicast to the ports that allow it (no IGMP querier: no snooping).
  for ((i = 0; i < n; i++)); do
    ip -n "$sw" link set dev "p$i" type bridge_slave mcast_flood "$flood"
  done
}

delay() {
  for ((i = 0; i < n; i++)); do
    ip netns exec "$prefix$i" tc qdisc del dev eth0 root 2>/dev/null || true
    if [ "$ms" != 0 ]; then
      ip netns exec "$prefix$i" tc qdisc add dev eth0 root netem delay "${ms}ms"
    fi
  done
}

case $action in
  up) up ;;
  down) down ;;
  addr) addr "$i" ;;
  link) link "$i" "${4:-}" ;;
  delay) delay ;;
  multicast) multicast ;;
  *) usage ;;
esac
