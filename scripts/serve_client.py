#!/usr/bin/env python3
"""Client of `adamesh serve`'s /v1/stream (the `websockets` package, not our code): streams a WAV file from N
concurrent sessions, in real time (or as fast as the server takes it), and reports what came back.

Used by scripts/serve-load.sh (sessions vs latency) and tests/serve.rs (a decoder we did not write).
Prints one JSON object: per session the header, frame count, the latency_ms of every frame (the server's
measure: from the arrival of the end of the frame's own audio to the frame's departure), the done message;
and over all sessions p50/p99 latency, frames, drops, refusals.

    python scripts/serve_client.py --url ws://127.0.0.1:8750/v1/stream --wav assets/demo/demo.wav \
        --sessions 4 --realtime --lookahead-ms 40
"""

import argparse
import asyncio
import json
import resource
import sys
import time
import wave

import websockets


def read_wav(path):
    with wave.open(path, "rb") as w:
        if w.getsampwidth() != 2:
            raise SystemExit(f"{path}: need 16-bit PCM")
        return w.getframerate(), w.getnchannels(), w.readframes(w.getnframes())


def percentile(values, q):
    if not values:
        return None
    v = sorted(values)
    return v[min(len(v) - 1, round((len(v) - 1) * q))]


async def session(idx, args, rate, channels, pcm, results):
    headers = {"Authorization": f"Bearer {args.token}"} if args.token else None
    out = {"session": idx, "frames": 0, "latencies": [], "header": None, "done": None, "error": None,
           "close_code": None, "frame_indices_ok": True}
    start = {"type": "start", "sample_rate": rate, "channels": channels, "format": "s16le"}
    if args.lookahead_ms is not None:
        start["lookahead_ms"] = args.lookahead_ms
    if args.profile:
        start["profile"] = args.profile
    await asyncio.sleep(idx * args.stagger_ms / 1000)
    try:
        async with websockets.connect(args.url, additional_headers=headers, max_size=2**22,
                                      open_timeout=30, ping_interval=args.ping_interval,
                                      ping_timeout=args.ping_interval) as ws:
            await ws.send(json.dumps(start))
            bytes_per_chunk = int(rate * args.chunk_ms / 1000) * 2 * channels

            async def sender():
                t0 = time.monotonic()
                for r in range(args.repeat):
                    for i in range(0, len(pcm), bytes_per_chunk):
                        k = r * len(pcm) + i
                        if args.realtime:
                            due = t0 + k / (2 * channels * rate)
                            await asyncio.sleep(max(0.0, due - time.monotonic()))
                        await ws.send(pcm[i:i + bytes_per_chunk])
                if args.realtime:
                    # The last chunk's audio ends one chunk after it was due.
                    due = t0 + args.repeat * len(pcm) / (2 * channels * rate)
                    await asyncio.sleep(max(0.0, due - time.monotonic()))
                await ws.send(json.dumps({"type": "end"}))

            send_task = asyncio.create_task(sender())
            expected = 0
            async for msg in ws:
                if isinstance(msg, bytes):
                    continue
                m = json.loads(msg)
                if m["type"] == "header":
                    out["header"] = m
                elif m["type"] == "frame":
                    if m["frame"] != expected:
                        out["frame_indices_ok"] = False
                    expected = m["frame"] + 1
                    out["frames"] += 1
                    if m.get("latency_ms") is not None:
                        out["latencies"].append(m["latency_ms"])
                    if out["frames"] == 1:
                        out["first"] = {k: m[k] for k in ("frame", "time", "head")}
                        out["first"]["blendshapes"] = len(m["blendshapes"])
                    out["max_jaw_open"] = max(out.get("max_jaw_open", 0.0),
                                              m["blendshapes"][out["header"]["blendshape_names"].index("jawOpen")])
                elif m["type"] == "done":
                    out["done"] = m
                elif m["type"] == "error":
                    out["error"] = m["message"]
            send_task.cancel()
            out["close_code"] = ws.close_code
    except websockets.exceptions.ConnectionClosed as e:
        out["close_code"] = e.rcvd.code if e.rcvd else None
        if out["done"] is None and out["error"] is None:
            out["error"] = f"connection closed: {e}"
    except Exception as e:  # noqa: BLE001 (reported, the other sessions go on)
        out["error"] = out["error"] or f"{type(e).__name__}: {e}"
    results[idx] = out


async def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--url", required=True)
    p.add_argument("--wav", required=True)
    p.add_argument("--sessions", type=int, default=1)
    p.add_argument("--realtime", action="store_true", help="send audio at its own pace (else as fast as taken)")
    p.add_argument("--repeat", type=int, default=1, help="stream the file this many times per session")
    p.add_argument("--chunk-ms", type=float, default=20.0)
    p.add_argument("--stagger-ms", type=float, default=0.0, help="start session i at i * this")
    p.add_argument("--lookahead-ms", type=int)
    p.add_argument("--profile")
    p.add_argument("--token")
    p.add_argument("--ping-interval", type=float, default=20.0,
                   help="keepalive ping period and timeout, s (websockets' default 20)")
    p.add_argument("--keep-latencies", action="store_true", help="keep every frame's latency in the JSON")
    args = p.parse_args()
    rate, channels, pcm = read_wav(args.wav)
    results = [None] * args.sessions
    t0 = time.monotonic()
    await asyncio.gather(*(session(i, args, rate, channels, pcm, results) for i in range(args.sessions)))
    wall = time.monotonic() - t0
    lat = [x for r in results for x in r["latencies"]]
    summary = {
        "sessions": args.sessions,
        "completed": sum(1 for r in results if r["done"] is not None),
        "refused": sum(1 for r in results if r["close_code"] == 1013),
        "errors": [r["error"] for r in results if r["error"]],
        "frames": sum(r["frames"] for r in results),
        "frames_dropped": sum((r["done"] or {}).get("frames_dropped", 0) for r in results),
        "latency_p50_ms": percentile(lat, 0.5),
        "latency_p99_ms": percentile(lat, 0.99),
        "latency_max_ms": max(lat) if lat else None,
        "wall_s": wall,
        # This client's own CPU (it shares the machine with the server under test).
        "client_cpu_s": (lambda r: r.ru_utime + r.ru_stime)(resource.getrusage(resource.RUSAGE_SELF)),
    }
    if not args.keep_latencies:
        for r in results:
            r["latencies"] = len(r["latencies"])
    json.dump({"summary": summary, "results": results}, sys.stdout)
    print()


if __name__ == "__main__":
    asyncio.run(main())
