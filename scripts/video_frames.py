"""Frames of an ``eval.py --video`` MP4 for a page: a GIF of a stretch of it and a strip of
frames side by side (how the README's landing figures were made).

    python scripts/video_frames.py landing.mp4 --start 5 --end 8 --gif docs/figures/landing.gif \
        --strip docs/figures/landing_frames.png --strip-every 0.1 --strip-count 6
"""

import argparse

import imageio
import numpy as np
from PIL import Image


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("video", help="an MP4 written by eval.py --video")
    parser.add_argument("--start", type=float, default=0.0, help="first second of the stretch")
    parser.add_argument("--end", type=float, default=None, help="last second (default: the end)")
    parser.add_argument("--gif", help="GIF of the stretch, played at the video's rate / --gif-every")
    parser.add_argument("--gif-every", type=int, default=2, help="keep every N-th frame in the GIF")
    parser.add_argument("--gif-colors", type=int, default=64, help="colours of the GIF's one palette")
    parser.add_argument("--strip", help="PNG: --strip-count frames from --start, --strip-every s apart")
    parser.add_argument("--strip-every", type=float, default=0.1)
    parser.add_argument("--strip-count", type=int, default=6)
    args = parser.parse_args(argv)
    reader = imageio.get_reader(args.video)
    fps = reader.get_meta_data()["fps"]
    frames = np.stack([f for f in reader])  # (frames, height, width, 3); list() would ask len(): inf
    reader.close()
    first = round(args.start * fps)
    last = len(frames) if args.end is None else round(args.end * fps)
    if args.gif:  # one palette for all frames, undithered: the MP4's noise would bloat the GIF
        kept = [Image.fromarray(f) for f in frames[first:last:args.gif_every]]
        palette = kept[len(kept) // 2].quantize(colors=args.gif_colors, dither=Image.Dither.NONE)
        kept = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in kept]
        kept[0].save(args.gif, save_all=True, append_images=kept[1:], loop=0,
                     duration=round(1000 * args.gif_every / fps), optimize=True)
        print(f"wrote {args.gif} ({len(kept)} frames, {fps / args.gif_every:g} frames/s)")
    if args.strip:
        picked = [first + round(i * args.strip_every * fps) for i in range(args.strip_count)]
        Image.fromarray(np.concatenate(frames[picked], axis=1)).save(args.strip)
        print(f"wrote {args.strip} (frames {picked} of {len(frames)}, {args.strip_every:g} s apart)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
