"""Child process of the kill -9 test: ingest a synthetic feed forever, printing the acknowledged count.

`python -m tests.mapstore.durability_child DB_PATH BATCH`: after each batch's commit it prints
`ack <total acknowledged>` (flushed), the same rule the service follows before it publishes a sample.
"""

from __future__ import annotations

import sys

from services.mapstore.core import MapStore
from services.mapstore.storage import SampleStore
from sim import mapstore_synthetic as synthetic


def main() -> int:
    path, batch = sys.argv[1], int(sys.argv[2])
    ms = MapStore(SampleStore(path))
    ms.load()
    cam = synthetic.demo_camera()
    acked = ms.store.count()
    print(f"ack {acked}", flush=True)
    lap = 0
    while True:
        msgs, _ = synthetic.feed(cam, n=900, seed=lap, t0_ns=1_000_000_000 + lap * 10**12)
        for k in range(0, len(msgs), batch):
            acked += len(ms.ingest(msgs[k : k + batch]))
            sys.stdout.write(f"ack {acked}\n")
            sys.stdout.flush()
        lap += 1


if __name__ == "__main__":
    sys.exit(main())
