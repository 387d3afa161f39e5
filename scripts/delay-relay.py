#!/usr/bin/env python3
"""A TCP (or UDP) relay that delays everything by a fixed time in each direction, order kept.

The kernel of these build machines has no netem qdisc, so scripts/bench-remote.sh puts this
relay on the link's rig end: the policy host dials the relay, the relay dials the hub, and
each chunk read (each datagram, with --udp: QUIC) is written out DELAY_MS later. Packet loss
is the kernel's own (iptables statistic on the link), so TCP's and QUIC's retransmissions
are real.

Threads, not an event loop: an event loop's timers wake through epoll, whose timeout Python
rounds up to the next millisecond, so every chunk left up to 1 ms late in each direction (the
loop's round trip measured 0.7-1.5 ms over its bound through the asyncio version of this
relay). `time.sleep` wakes through clock_nanosleep, within tens of microseconds.

    delay-relay.py [--udp] LISTEN_HOST:PORT TARGET_HOST:PORT DELAY_MS
"""
import queue
import socket
import sys
import threading
import time


def release(items, send):
    """Sends each queued item when it is due, in the order queued; None ends it."""
    while True:
        due, item = items.get()
        if item is None:
            return
        wait = due - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        try:
            send(item)
        except OSError:
            return


def start(target, *args):
    threading.Thread(target=target, args=args, daemon=True).start()


def tcp_pump(src, dst, delay_s):
    items = queue.SimpleQueue()
    releaser = threading.Thread(target=release, args=(items, dst.sendall), daemon=True)
    releaser.start()
    try:
        while True:
            data = src.recv(65536)
            if not data:
                break
            items.put((time.monotonic() + delay_s, data))
    except OSError:
        pass
    items.put((0.0, None))
    releaser.join()
    try:
        dst.shutdown(socket.SHUT_WR)
    except OSError:
        pass


def tcp(listen, target, delay_s):
    server = socket.create_server(listen)
    print("ready", flush=True)
    while True:
        client, _ = server.accept()
        try:
            upstream = socket.create_connection(target)
        except OSError:
            client.close()
            continue
        # As asyncio's streams do: a small write goes out at once, not after Nagle's wait.
        for s in (client, upstream):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        start(tcp_pump, client, upstream, delay_s)
        start(tcp_pump, upstream, client, delay_s)


def udp(listen, target, delay_s):
    """Each client address gets a socket of its own towards the target, as a NAT would."""
    front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    front.bind(listen)
    outward, inward = queue.SimpleQueue(), queue.SimpleQueue()
    start(release, outward, lambda item: item[0].send(item[1]))
    start(release, inward, lambda item: front.sendto(item[1], item[0]))

    def back(sock, addr):
        while True:
            try:
                data = sock.recv(65536)
            except OSError:
                # An ICMP refusal (the hub not up yet) surfaces here: the next datagram retries.
                continue
            inward.put((time.monotonic() + delay_s, (addr, data)))

    upstream = {}
    print("ready", flush=True)
    while True:
        data, addr = front.recvfrom(65536)
        sock = upstream.get(addr)
        if sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.connect(target)
            upstream[addr] = sock
            start(back, sock, addr)
        outward.put((time.monotonic() + delay_s, (sock, data)))


def address(text):
    host, port = text.rsplit(":", 1)
    return host, int(port)


def main():
    args = sys.argv[1:]
    use_udp = bool(args) and args[0] == "--udp"
    if use_udp:
        args = args[1:]
    if len(args) != 3:
        sys.exit(__doc__)
    listen, target, delay_s = address(args[0]), address(args[1]), float(args[2]) / 1000.0
    (udp if use_udp else tcp)(listen, target, delay_s)


if __name__ == "__main__":
    main()
