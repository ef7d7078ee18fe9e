#!/usr/bin/env python3
"""Hostile-client probes against a ugv-fdi binary, for before/after figures (issue 11): a ping
flood without reading, 300 partial headers, 3,000 idle sockets, 1,000 streams of one vehicle,
and the refusals. Prints one JSON line. Standard library only.

usage: python3 benches/hostile_probe.py target/release/ugv-fdi [extra serve args...]"""
import base64, json, os, socket, struct, subprocess, sys, tempfile, time, urllib.request, urllib.error

BIN = sys.argv[1]
EXTRA = sys.argv[2:]
ADMIN = "probe-admin"

def start():
    d = tempfile.mkdtemp()
    free = socket.socket(); free.bind(("127.0.0.1", 0)); chosen = free.getsockname()[1]; free.close()
    p = subprocess.Popen([BIN, "serve", "--bind", f"127.0.0.1:{chosen}", "--db", os.path.join(d, "p.db"),
                          "--admin-token", ADMIN] + EXTRA, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         env={**os.environ, "RUST_LOG": "info", "NO_COLOR": "1"}, text=True)
    port = None
    while port is None:
        line = p.stdout.readline()
        if not line:
            raise SystemExit("server ended")
        if "listening on http://" in line:
            port = chosen
    import threading
    threading.Thread(target=lambda: [None for _ in p.stdout], daemon=True).start()
    return p, port

def rss(p):
    for l in open(f"/proc/{p.pid}/status"):
        if l.startswith("VmRSS:"):
            return int(l.split()[1])

def fds(p):
    return len(os.listdir(f"/proc/{p.pid}/fd"))

def http(port, method, path, body=None, token=ADMIN, headers=None):
    h = {"Authorization": f"Bearer {token}"} if token else {}
    h.update(headers or {})
    data = None
    if body is not None:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        h.setdefault("Content-Type", "application/json")
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=data, method=method, headers=h)
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()
    except Exception as e:
        return None, str(e).encode()

def ws_connect(port, path, headers, rcvbuf=None):
    s = socket.socket()
    if rcvbuf:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    extra = "".join(f"{k}: {v}\r\n" for k, v in headers.items())
    s.sendall((f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n{extra}\r\n").encode())
    resp = b""
    while b"\r\n\r\n" not in resp:
        c = s.recv(1)
        if not c:
            break
        resp += c
    return s, int(resp.split()[1]) if resp else None

def frame(opcode, payload):
    mask = os.urandom(4)
    n = len(payload)
    head = bytes([0x80 | opcode])
    head += bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n)
    return head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))

def register(port, vid, cfg=None):
    st, b = http(port, "PUT", f"/api/v1/vehicles/{vid}", cfg or {"friction": 1.2})
    return st, (json.loads(b).get("token") if st in (200, 201) else None)

out = {}
p, port = start()
time.sleep(0.5)
_, tok = register(port, "v1")

# 1. ping flood without reading
s, st = ws_connect(port, "/api/v1/vehicles/v1/stream", {"Authorization": f"Bearer {tok}"}, rcvbuf=4096)
r0 = rss(p); peak = r0; t0 = time.time(); closed_at = None
s.setblocking(False)
ping = frame(0x9, b"p" * 125)
pending = b""
while time.time() - t0 < 10:
    try:
        if not pending:
            pending = ping * 64
        n = s.send(pending); pending = pending[n:]
    except BlockingIOError:
        time.sleep(0.001)
    except OSError:
        closed_at = time.time() - t0; break
    peak = max(peak, rss(p))
if closed_at is None:
    # Did the server close it? Read what is queued, up to 15 s.
    s.setblocking(True); s.settimeout(1)
    end = time.time() + 15
    try:
        while time.time() < end:
            try:
                if not s.recv(1 << 20):
                    closed_at = time.time() - t0
                    break
            except socket.timeout:
                pass
    except OSError:
        closed_at = time.time() - t0
s.close()
out["ping_flood"] = {"rss_start_mib": round(r0 / 1024, 1), "rss_peak_mib": round(peak / 1024, 1),
                     "closed_after_s": None if closed_at is None else round(closed_at, 1)}

# 2. 300 partial headers
socks = []
for _ in range(300):
    c = socket.create_connection(("127.0.0.1", port)); c.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: ")
    c.settimeout(0.01); socks.append(c)
f0 = fds(p); t0 = time.time(); alive = set(range(300))
while alive and time.time() - t0 < 15:
    for i in list(alive):
        try:
            if socks[i].recv(1024) == b"":
                alive.discard(i)
        except socket.timeout:
            pass
        except OSError:
            alive.discard(i)
    time.sleep(0.2)
out["partial_headers"] = {"open_after_15s": len(alive), "closed": 300 - len(alive), "server_fds_while_open": f0}
for c in socks: c.close()

# 3. 3000 idle sockets that send nothing
time.sleep(1)
f0 = fds(p)
idle = []
for _ in range(3000):
    try:
        idle.append(socket.create_connection(("127.0.0.1", port), timeout=2))
    except OSError:
        break
time.sleep(1)
f1 = fds(p)
time.sleep(12)
f2 = fds(p)
out["idle_3000"] = {"server_fds_before": f0, "after_1s": f1, "after_13s": f2, "healthz": http(port, "GET", "/healthz", token=None)[0]}
for c in idle: c.close()

# 4. 1000 parallel streams of one vehicle
time.sleep(1)
streams = []
for _ in range(1000):
    s, st = ws_connect(port, "/api/v1/vehicles/v1/stream", {"Authorization": f"Bearer {tok}"})
    streams.append((s, st))
time.sleep(2)
import select
data = {s.fileno(): b"" for s, _ in streams}
ended = set()
end = time.time() + 3
while time.time() < end:
    r, _, _ = select.select([s for s, _ in streams if s.fileno() not in ended], [], [], 0.2)
    for s in r:
        try:
            c = s.recv(65536)
        except OSError:
            c = b""
        data[s.fileno()] += c
        if not c or b"replaced" in data[s.fileno()]:
            ended.add(s.fileno())
open_count = sum(1 for s, _ in streams if s.fileno() not in ended)
for s, _ in streams:
    s.close()
out["streams_1000_one_vehicle"] = {"accepted_101": sum(1 for _, st in streams if st == 101), "still_open": open_count}

# 5. defects
_, tok2 = register(port, "v2")
codes = {}
codes["unknown_id_bogus_token"] = http(port, "POST", "/api/v1/vehicles/nosuch/samples", [], token="bogus")[0]
codes["known_id_bogus_token"] = http(port, "POST", "/api/v1/vehicles/v2/samples", [], token="bogus")[0]
s, st = ws_connect(port, f"/api/v1/alarms/stream?access_token={ADMIN}", {}); s.close()
codes["access_token_without_origin"] = st
s, st = ws_connect(port, f"/api/v1/alarms/stream?access_token={ADMIN}", {"Origin": f"https://127.0.0.1:{port}"}); s.close()
codes["access_token_https_origin"] = st
codes["since_2026-13-45T99:99:99Z"] = http(port, "GET", "/api/v1/alarms?since=2026-13-45T99:99:99Z")[0]
st, b = http(port, "POST", "/api/v1/vehicles/v2/samples",
             b'[{"t": 0, "t": 7, "y": [0,0,0,0], "tau": [0,0,0,0]}]', token=tok2)
codes["duplicate_key_accepted"] = json.loads(b).get("accepted") if st == 200 else st
codes["noise_1e308"] = register(port, "v3", {"noise": {"x": 1e308}})[0]
codes["friction_1e308"] = register(port, "v4", {"friction": 1e308})[0]
codes["wheel_radius_1e-320"] = register(port, "v5", {"params": {"wheel_radius": 1e-320}})[0]
junk = json.dumps([{"t": k, "y": "no"} for k in range(100000)]).encode()
st, b = http(port, "POST", "/api/v1/vehicles/v2/samples", junk, token=tok2)
codes["reply_bytes_for_100000_bad_items_request_bytes"] = [len(b), len(junk)]
st, b = http(port, "GET", "/api/v1/vehicles/v2")
codes["vehicle_samples_rejected_after"] = json.loads(b).get("samples_rejected")
out["defects"] = codes
out["alive"] = http(port, "GET", "/healthz", token=None)[0]
p.send_signal(2); p.wait(30)
print(json.dumps(out))
