"""Foxglove live view: a WebSocket client on 127.0.0.1 receives the scan."""

from __future__ import annotations

import asyncio
import json
import struct

import numpy as np

from optctl.app.live_view import FoxgloveView
from optctl.core import messages as m
from optctl.core.bus import Bus
from optctl.core.robot import RobotProfile


def test_a_websocket_client_receives_a_scan(capsys):
    import websockets

    view = FoxgloveView(RobotProfile(), port=0)
    assert f"ws://127.0.0.1:{view.port}" in capsys.readouterr().err  # where to connect
    bus = Bus()
    view.attach(bus)

    async def client():
        uri = f"ws://127.0.0.1:{view.port}"
        async with websockets.connect(uri, subprotocols=["foxglove.sdk.v1"]) as ws:
            channels = {}
            while "/scan" not in channels:
                message = json.loads(await asyncio.wait_for(ws.recv(), 5))
                if message["op"] == "advertise":
                    channels.update({c["topic"]: c for c in message["channels"]})
            assert {"/map", "/path", "/pose", "/footprint"} <= set(channels)
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": channels["/scan"]["id"]}]}))
            await asyncio.sleep(0.3)
            bus.publish("scan", m.LaserScan(0.1, -1.57, 0.01745, np.full(181, 2.0), 0.05,
                                            80.0))
            while True:
                data = await asyncio.wait_for(ws.recv(), 5)
                if isinstance(data, bytes):
                    opcode, subscription, _ = struct.unpack_from("<BIQ", data)
                    return opcode, subscription, channels["/scan"]["schemaName"], len(data)

    try:
        opcode, subscription, schema, size = asyncio.run(client())
    finally:
        view.close()
    assert (opcode, subscription) == (1, 1)  # message data for our subscription
    assert schema == "foxglove.LaserScan" and size > 181 * 4
