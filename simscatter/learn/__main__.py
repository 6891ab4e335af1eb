"""``python -m simscatter.learn train ...``: train the baseline U-Net (docs/learning.md).

A thin command line over :func:`simscatter.learn.train.train`: one line per epoch (mean loss,
seconds, crops per second), then the weights file's path. Bad input is one line
``simscatter: error: ...`` and exit 2; Ctrl-C exits 130 and the same command resumes.
"""
from __future__ import annotations

import argparse
import sys

from .._errors import EXIT_INTERRUPTED, ArgumentParser, exit_code_of_bad_input


def parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="python -m simscatter.learn", description="Train the baseline U-Net on a dataset in the "
                "MuS-Polar3D layout (PyTorch, CPU).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)
    t = sub.add_parser("train", help="train a network; writes one weights file (and OUT.ckpt to resume)",
                       description="Train a U-Net for descattering or normals; rerun the same command to resume.")
    t.add_argument("--dataset", required=True, help="folder in the MuS-Polar3D layout (MuS-Polar3D_Mat/...)")
    t.add_argument("--task", required=True, choices=("descatter", "normals"),
                   help="descatter: turbid images -> CleanWater; normals: images, DoP, AoP -> unit normals")
    t.add_argument("--out", required=True, help="the weights file to write, e.g. unet.pt (OUT.ckpt beside it)")
    t.add_argument("--epochs", type=int, default=20, help="epochs; each sample gives one crop per epoch (default 20)")
    t.add_argument("--batch", type=int, default=8, help="crops per step (default 8)")
    t.add_argument("--crop", type=int, default=256, help="crop side [px] (default 256, the paper's)")
    t.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default 1e-3, the paper's)")
    t.add_argument("--seed", type=int, default=0, help="seed of the initial weights and the data order (default 0; stored)")
    t.add_argument("--width", type=int, help="channels of the first level (default 24, or --init's)")
    t.add_argument("--depth", type=int, help="levels of 2x2 pooling (default 4, or --init's)")
    t.add_argument("--norm", choices=("batch", "group"), help="normalisation layers (default group, or --init's)")
    t.add_argument("--init", help="a weights file of the same task to start from (fine-tuning)")
    t.add_argument("--split", default="train", choices=("train", "val", "test", "all"),
                   help="the split list to train on (default train)")
    t.add_argument("--names", help="comma-separated sample names instead of a split list")
    t.add_argument("--threads", type=int, help="torch CPU threads (default: torch's, the cores)")
    t.add_argument("--checkpoint-every", type=int, default=1, help="write OUT.ckpt every N epochs (default 1)")
    return p


@exit_code_of_bad_input
def main(argv=None) -> int:
    args = parser().parse_args(argv)
    out = args.out
    try:
        from .train import train
        names = None if args.names is None else [n for n in args.names.split(",") if n.strip()]
        losses = train(args.dataset, args.task, args.out, epochs=args.epochs, batch=args.batch, crop=args.crop,
                       lr=args.lr, seed=args.seed, width=args.width, depth=args.depth, norm=args.norm,
                       init=args.init, names=names, split=args.split, threads=args.threads,
                       log=lambda line: print(line, flush=True), checkpoint_every=args.checkpoint_every)
    except KeyboardInterrupt:
        from .train import checkpoint_path
        sys.stderr.write(f"simscatter: interrupted; rerun the same command to resume from {checkpoint_path(out)}\n")
        return EXIT_INTERRUPTED
    print(f"wrote {out} ({len(losses)} epochs, final loss {losses[-1]:.5f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
