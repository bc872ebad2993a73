"""Feature caching throughput: recorded frames encoded with their two augmented copies (shifted,
relit with dropout), images per second, for the int8 and float32 encoders in one run, beside the
bare encoder's throughput on the same images.

    python -m tng_studio.benchmarks.cache --project demo [--passes 3] [--json]

It writes to a scratch folder, never to the project's cache. The figure counts every encoded
image (three per frame), as the training job's log does; it includes reading the JPEG frames,
the augmentations and saving the cache file.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tng_studio.errors import TngError


def run(project: str, passes: int = 3, precisions: Sequence[str] = ("int8", "fp32")) -> dict[str, Any]:
    from tng_studio.learning.encoder import load_encoder
    from tng_studio.learning.features import cache_features
    from tng_studio.projects import open_project

    result: dict[str, Any] = {"project": project, "target_images_per_s": 500}
    with open_project(project) as store:
        todo = [p for p in store.passes() if p.status == "complete"][:passes]
        if not todo:
            raise TngError(f"project {project!r} has no complete pass to cache; record one first")
        frames = sum(len(store.frames(p.id)) for p in todo)
        sample = np.stack([store.load_image(f.image) for f in store.frames(todo[0].id)[:192]])
        result.update(passes=[p.id for p in todo], frames=frames)
        for precision in precisions:
            encoder = load_encoder("onnx", precision=precision)  # type: ignore[arg-type]
            encoder.encode_pooled(sample[:16])  # warm up
            t = time.perf_counter()
            for i in range(0, len(sample), 64):  # as cache_features: 64 frames x 3 copies per call
                encoder.encode_pooled(np.concatenate([sample[i : i + 64]] * 3))
            bare = 3 * len(sample) / (time.perf_counter() - t)
            with tempfile.TemporaryDirectory(prefix="bench-cache-") as scratch:
                stats = cache_features(store, encoder, todo, folder=Path(scratch))
            result[precision] = {
                "encoder": encoder.id,
                "images": stats.images,
                "seconds": round(stats.seconds, 2),
                "images_per_s": round(stats.images_per_s, 1),
                "bare_encoder_images_per_s": round(bare, 1),
                "caching_over_bare": round(stats.images_per_s / bare, 3),
                "int8_refusal": getattr(encoder, "int8_refusal", None),
            }
    if "int8" in result and "fp32" in result:
        result["int8_over_fp32"] = round(result["int8"]["images_per_s"] / result["fp32"]["images_per_s"], 2)
    return result


def main(argv: Sequence[str] | None = None) -> int:
    description = __doc__.splitlines()[0] if __doc__ else None
    parser = argparse.ArgumentParser(prog="python -m tng_studio.benchmarks.cache", description=description)
    parser.add_argument("--project", required=True)
    parser.add_argument("--passes", type=int, default=3, help="complete passes to cache (default 3)")
    parser.add_argument("--precision", choices=["int8", "fp32", "both"], default="both")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    precisions = ("int8", "fp32") if args.precision == "both" else (args.precision,)
    try:
        result = run(args.project, args.passes, precisions)
    except TngError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"feature caching of {len(result['passes'])} passes ({result['frames']} frames, 3 images each) of {args.project}")
    for precision in precisions:
        r = result[precision]
        print(
            f"  {precision:>4}: {r['images_per_s']:6.0f} images/s caching ({r['seconds']:.1f} s), bare encoder "
            f"{r['bare_encoder_images_per_s']:6.0f} images/s, caching / bare {r['caching_over_bare']:.2f}   [{r['encoder']}]"
        )
    for precision in precisions:
        if result[precision]["int8_refusal"]:
            print(f"  note: {result[precision]['int8_refusal']}")
    if "int8_over_fp32" in result:
        print(f"  int8 / fp32 caching: {result['int8_over_fp32']:.2f}x   (target >= {result['target_images_per_s']} images/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
