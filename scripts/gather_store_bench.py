"""Times a kernel of 8 table gathers into 8 outputs, evaluated by Dr.Jit's ``dr.eval`` and by
``render.device.evaluate`` (every gather ahead of the first store), on 1.6 M lanes: the
machine's penalty for a gather issued after a pending non-temporal store.

  python scripts/gather_store_bench.py [--repeats N]
"""

from __future__ import annotations

import argparse
import statistics
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=9, help="timed launches per variant (median)")
    args = parser.parse_args()
    from mixray import backend

    backend.ensure_variant()
    import drjit as dr
    import mitsuba as mi

    from mixray.render.device import evaluate

    lanes = 1 << 20 | 1 << 19  # a secondary tile's size class (1.6 M)
    table = dr.arange(mi.Float, 4096) * 1.5
    index = dr.arange(mi.UInt32, lanes) * 7 % 4096
    dr.eval(table, index)

    def outputs():
        return [dr.gather(mi.Float, table, (index + k) % 4096) for k in range(8)]

    def summed():
        return [sum(outputs())]

    def median_ms(make, launch) -> float:
        times = []
        for _ in range(args.repeats + 1):  # the first launch compiles
            values = make()
            dr.sync_thread()
            start = time.perf_counter()
            launch(values)
            dr.sync_thread()
            times.append(time.perf_counter() - start)
        return 1e3 * statistics.median(times[1:])

    plain, ordered, one = median_ms(outputs, dr.eval), median_ms(outputs, evaluate), median_ms(summed, dr.eval)
    print(f"8 gathers -> 8 outputs, dr.eval:  {plain:7.1f} ms")
    print(f"8 gathers -> 8 outputs, evaluate: {ordered:7.1f} ms  ({plain / ordered:.1f} x faster)")
    print(f"8 gathers -> 1 output (their sum): {one:6.1f} ms")


if __name__ == "__main__":
    main()
