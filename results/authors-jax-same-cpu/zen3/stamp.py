import sys, time, datetime
buf = b""
out = sys.stdout
while True:
    c = sys.stdin.buffer.read1(4096)
    if not c:
        break
    buf += c
    while True:
        i = min([j for j in (buf.find(b"\n"), buf.find(b"\r")) if j >= 0], default=-1)
        if i < 0:
            break
        line, buf = buf[:i], buf[i+1:]
        t = time.time()
        d = datetime.datetime.utcfromtimestamp(t).strftime('%Y-%m-%dT%H:%M:%S.%f')[:-3]
        out.write(f"{d} {t:.3f} | {line.decode(errors='replace')}\n")
        out.flush()
