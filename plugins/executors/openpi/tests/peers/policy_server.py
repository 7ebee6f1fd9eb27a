"""An openpi policy server built as openpi's is (websockets + openpi_client.msgpack_numpy):
the Rust client's interop peer. Not openpi's own server (PyPI `openpi` is an empty
package without it); the protocol steps are the same: metadata frame first, one reply per
observation, a traceback text frame then close 1011 on error, GET /healthz -> 200 OK.

The policy is scripted by the observation's `prompt`:
  "echo"  -> {"actions": (H, D) float32 from `horizon`/`dim`, "echo": the observation}
  "fail"  -> raises ValueError (text frame + 1011)
  "slow"  -> answers after 1 s, pinging the client meanwhile (it must pong)
  "hang"  -> never answers
Prints `listening <port>` once ready. Pings every 0.1 s with a 0.5 s timeout so a
client that does not answer pings is dropped quickly.
"""

import asyncio
import http
import sys
import traceback

import numpy as np
import websockets.asyncio.server
import websockets.frames
from openpi_client import msgpack_numpy


def actions(obs):
    horizon = int(obs.get("horizon", 15))
    dim = int(obs.get("dim", 8))
    return (np.arange(horizon * dim, dtype=np.float32).reshape(horizon, dim) / 100.0)


async def handler(ws):
    packer = msgpack_numpy.Packer()
    await ws.send(packer.pack({"server": "pvla-test", "action_horizon": np.int64(15)}))
    while True:
        try:
            obs = msgpack_numpy.unpackb(await ws.recv())
            prompt = obs.get("prompt")
            if prompt == "fail":
                raise ValueError("scripted failure for the interop test")
            if prompt == "slow":
                await asyncio.sleep(1.0)
            if prompt == "hang":
                await asyncio.sleep(3600)
            reply = {"actions": actions(obs), "echo": obs, "policy_timing": {"infer_ms": 1.5}}
            await ws.send(packer.pack(reply))
        except websockets.ConnectionClosed:
            break
        except Exception:
            await ws.send(traceback.format_exc())
            await ws.close(
                code=websockets.frames.CloseCode.INTERNAL_ERROR,
                reason="Internal server error. Traceback included in previous frame.",
            )
            raise


def healthz(connection, request):
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


async def main():
    async with websockets.asyncio.server.serve(
        handler,
        "127.0.0.1",
        0,
        compression=None,
        max_size=None,
        ping_interval=0.1,
        ping_timeout=0.5,
        process_request=healthz,
    ) as server:
        port = server.sockets[0].getsockname()[1]
        print(f"listening {port}", flush=True)
        await server.serve_forever()


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
