"""Drive a running ``pushlab serve`` over HTTP: read the state, change a gain, push, score a trial.

    pushlab serve &                                  # in another terminal
    python examples/02_http_api.py [--url http://127.0.0.1:8000] [--token TOKEN]

Every action of the dashboard is such a call (OpenAPI at ``/docs``). Shows ``GET /api/state``,
``PATCH /api/gains``, ``POST /api/trials`` and ``POST /api/push``, and ``GET /api/trials/{id}``
for the scored trial.
"""

from __future__ import annotations

import argparse
import time

import httpx


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--url", default="http://127.0.0.1:8000")
    p.add_argument("--token", default=None, help="the server's token (needed off loopback)")
    p.add_argument("--impulse", type=float, default=1.0, help="[N*s]")
    args = p.parse_args()

    headers = {"Authorization": f"Bearer {args.token}"} if args.token else {}
    with httpx.Client(base_url=args.url, headers=headers, timeout=10) as api:
        state = api.get("/api/state").raise_for_status().json()
        print(f"{state['status']} at t = {state['time']:.2f} s, CP {state['cp_est']}")
        kp = api.get("/api/gains").raise_for_status().json()["gains"]["sagittal.ankle"]["kp"]
        api.patch("/api/gains", json={"sagittal.ankle": {"kp": kp}}).raise_for_status()
        trial = api.post("/api/trials", json={"seconds": 3.0, "label": "example"}).raise_for_status().json()
        api.post("/api/push", json={"impulse_Ns": args.impulse, "direction_deg": 0.0}).raise_for_status()
        while (done := api.get(f"/api/trials/{trial['id']}").raise_for_status().json())["status"] == "recording":
            time.sleep(0.2)
        print(f"trial {done['id']}: {'recovered' if done['recovered'] else 'not recovered'}, "
              f"max CP error {done['max_cp_error_m']:.3f} m")


if __name__ == "__main__":
    main()
