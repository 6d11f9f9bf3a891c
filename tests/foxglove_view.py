"""A Foxglove WebSocket client written from the protocol's description (the `websockets`
library, no Foxglove code): connects to `isochronctl view`, reads the server's info and
advertisements, subscribes to every channel, collects messages for a while and prints what it
saw as one JSON object.

    python foxglove_view.py ws://127.0.0.1:PORT SECONDS [SUBPROTOCOL]

SUBPROTOCOL: the one name of the protocol offered (default foxglove.sdk.v1; the older
foxglove.websocket.v1 is what @foxglove/ws-protocol's FoxgloveClient offers).
"""

import asyncio
import json
import struct
import sys
import time

import websockets

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


async def main(url, seconds, subprotocol):
    out = {"server": None, "channels": {}, "received": {}, "ticks": [], "state_q0": []}
    async with websockets.connect(url, subprotocols=[subprotocol], max_size=None) as ws:
        out["subprotocol"] = ws.subprotocol
        by_sub = {}
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=max(0.01, deadline - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    out["server"] = msg["name"]
                elif msg["op"] == "advertise":
                    subs = []
                    for c in msg["channels"]:
                        out["channels"][c["topic"]] = {
                            "encoding": c["encoding"],
                            "schemaName": c["schemaName"],
                            "schemaEncoding": c.get("schemaEncoding"),
                        }
                        sub = len(by_sub) + 1
                        by_sub[sub] = c["topic"]
                        subs.append({"id": sub, "channelId": c["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            if frame[0] != MESSAGE_DATA:
                continue
            sub, log_time = struct.unpack_from("<IQ", frame, 1)
            topic = by_sub[sub]
            out["received"][topic] = out["received"].get(topic, 0) + 1
            payload = frame[13:]
            if topic == "controller/ticks":
                tick = json.loads(payload)
                out["ticks"].append({"seq": tick["seq"], "phase": tick["latent"][0], "log_time": log_time})
            elif topic == "robot/state" and len(out["state_q0"]) < 5:
                out["state_q0"].append(json.loads(payload)["q"][0])
    print(json.dumps(out))


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], float(sys.argv[2]), sys.argv[3] if len(sys.argv) > 3 else SUBPROTOCOL))
