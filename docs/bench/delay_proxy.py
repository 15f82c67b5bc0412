#!/usr/bin/env python3
"""A TCP proxy that delays every chunk by MEAN_MS +/- JITTER_MS (uniform), keeping order, in
both directions: a user-space stand-in for netem's delay where the kernel has no netem. It
cannot lose packets: TCP's retransmissions are the kernel's, below it.

    python3 docs/bench/delay_proxy.py LISTEN_PORT TARGET_PORT MEAN_MS JITTER_MS

e.g. `17448 17447 1.0 0.3`, with host B's Zenoh config connecting to tcp/127.0.0.1:17448
(docs/bench/link-delay.md)."""
import random, socket, sys, threading, time, collections

LISTEN, TARGET = int(sys.argv[1]), int(sys.argv[2])
MEAN, JITTER = float(sys.argv[3]) / 1e3, float(sys.argv[4]) / 1e3

def pump(src, dst):
    q = collections.deque(); cv = threading.Condition(); done = [False]
    def reader():
        last = 0.0
        while True:
            try: b = src.recv(65536)
            except OSError: b = b''
            now = time.monotonic()
            due = max(last, now + random.uniform(MEAN - JITTER, MEAN + JITTER))
            last = due
            with cv:
                q.append((due, b)); cv.notify()
            if not b: return
    def writer():
        while True:
            with cv:
                while not q: cv.wait()
                due, b = q.popleft()
            while True:
                d = due - time.monotonic()
                if d <= 0: break
                time.sleep(d if d > 2e-4 else 0)
            if not b:
                try: dst.shutdown(socket.SHUT_WR)
                except OSError: pass
                return
            try: dst.sendall(b)
            except OSError: return
    threading.Thread(target=reader, daemon=True).start()
    threading.Thread(target=writer, daemon=True).start()

srv = socket.socket(); srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
srv.bind(("127.0.0.1", LISTEN)); srv.listen(8)
while True:
    c, _ = srv.accept()
    try:
        u = socket.create_connection(("127.0.0.1", TARGET))
    except OSError:
        c.close(); continue
    for s in (c, u): s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    pump(c, u); pump(u, c)
