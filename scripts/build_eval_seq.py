"""Build the cache of ``mixray eval-seq`` (run: python scripts/build_eval_seq.py [synthetic] [fr1_360]).

examples/eval_seq/synthetic/frame_NN.exr: per frame of the synthetic sequence its plate
(Mitsuba path, real only, 64 spp), truth (real + virtual, two independent halves of 32 spp)
and reference (mixray, unfiltered buffers, two independent halves of 512 spp: the halves'
difference measures the reference's own noise); examples/eval_seq/fr1_360/frame_NN.exr:
the fr1_360 frames' reference (two halves of 128 spp). Seeded (mixray.eval.sequence_eval).
"""

import argparse
import os
import time

import mixray  # noqa: F401  (sets up libLLVM before mitsuba loads)
from mixray import backend
from mixray.eval import sequence_eval

FOLDER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "examples", "eval_seq")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("parts", nargs="*", help="synthetic, fr1_360 (default both)")
    args = parser.parse_args()
    unknown = set(args.parts) - {"synthetic", "fr1_360"}
    if unknown:
        parser.error(f"unknown part {sorted(unknown)[0]!r}: choose synthetic, fr1_360")
    backend.use("cpu")
    for part in args.parts or ["synthetic", "fr1_360"]:
        t0 = time.perf_counter()
        (sequence_eval.build_synthetic if part == "synthetic" else sequence_eval.build_fr1)(os.path.normpath(FOLDER))
        print(f"{part}: {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
