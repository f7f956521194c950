"""`rig train`: train a slip classifier on a built dataset (alone, or under `torchrun --nproc_per_node N`)."""
from __future__ import annotations

import argparse

from rig.learning.compute_device import add_device_arg
from rig.errors import UserError


def parse_kernels(text: str) -> list[int]:
    try:
        ks = [int(k) for k in text.split(",") if k.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"kernels must be comma-separated integers, not {text!r}") from None
    if not ks or any(k < 1 for k in ks):
        raise argparse.ArgumentTypeError(f"kernels must be positive integers, not {text!r}")
    return ks


def register(sub) -> None:
    # Defaults live in rig.learning.train.TrainConfig (None here = take them); importing it would pull torch into
    # every `rig` start.
    p = sub.add_parser("train", help="train cnn-mstcn / cnn-tcn / cnn-lstm on a dataset (cached features)")
    p.add_argument("--dataset", required=True, help="dataset folder from `rig dataset build`")
    p.add_argument("--model", default="cnn-mstcn", choices=("cnn-mstcn", "cnn-tcn", "cnn-lstm"))
    p.add_argument("--modality", default="both", choices=("visual", "tactile", "both"))
    p.add_argument("--out", required=True, help="run folder to write (config, checkpoints, curve)")
    p.add_argument("--backbone", default=None, choices=("resnet18", "resnet34", "efficientnet_lite0"),
                   help="frozen image backbone (default resnet34 with --backbone-weights; without weights "
                        "efficientnet_lite0 with its package ImageNet weights)")
    p.add_argument("--backbone-weights", default=None,
                   help="torchvision-format state-dict FILE, 'package' (efficientnet_lite0) or 'random'")
    p.add_argument("--image-size", default="224x224", metavar="WxH",
                   help="the backbone's input in pixels (default 224x224, the paper's; 128x96 keeps the "
                        "camera's 4:3 at a quarter of the pixels: ResNet18 at 30 Hz on a 2-core CPU)")
    p.add_argument("--epochs", type=int, default=None, help="epochs (default: rig.learning.train.DEFAULT_EPOCHS)")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (default: rig.learning.train.DEFAULT_LR)")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--kernels", type=parse_kernels, default=[3, 5],
                   help="branch kernels of the visual/tactile MS-TCN: 3,5 (default, truly multi-scale) or 5,5 "
                        "(the paper's code: equal kernels)")
    p.add_argument("--fusion-kernels", type=parse_kernels, default=[3, 3], help="branch kernels of the fusion MS-TCN")
    p.add_argument("--relative", action=argparse.BooleanOptionalAction, default=True,
                   help="pair each frame's input with its change since the window's first frame (default on; "
                        "--no-relative gives the paper's inputs)")
    p.add_argument("--fusion", default="concat", choices=("concat", "agree"),
                   help="how --modality both joins the streams: concat (default, the paper's fusion MS-TCN) or "
                        "agree (a tactile head beside the fused one; p(slip) is the lesser of the two, so the camera "
                        "cannot call a slip the pads do not show)")
    p.add_argument("--visual-dropout", type=float, default=0.0, metavar="P",
                   help="modality dropout: the camera features of this fraction of training windows are zeroed, "
                        "so the model learns to decide from the pads alone (default 0)")
    p.add_argument("--augment", action="store_true",
                   help="draw training windows from augmented views too (mirrored, cropped, colour-jittered "
                        "camera and GelSight frames, each through the backbone once: rig.learning.augment_views)")
    p.add_argument("--weight-decay", type=float, default=0.0)
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last epoch")
    add_device_arg(p, what="training and the feature cache compute")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(handler=_train)


def _train(args: argparse.Namespace) -> int:
    from rig.learning.compute_device import pick_device
    from rig.learning.train import TrainConfig, train
    if args.batch_size < 1 or (args.epochs is not None and args.epochs < 1):
        raise UserError("--batch-size and --epochs must be at least 1")
    if not 0.0 <= args.visual_dropout < 1.0:
        raise UserError("--visual-dropout is a fraction of windows: at least 0, below 1")
    pick_device(args.device)                 # a GPU asked for and not there: said before anything is read
    given = {"epochs": args.epochs, "lr": args.lr}
    cfg = TrainConfig(dataset=args.dataset, out=args.out, model=args.model, modality=args.modality,
                      backbone=args.backbone, backbone_weights=args.backbone_weights,
                      image_size=args.image_size, batch_size=args.batch_size, seed=args.seed, kernels=args.kernels,
                      fusion_kernels=args.fusion_kernels, relative=args.relative, fusion=args.fusion,
                      visual_dropout=args.visual_dropout, augment=args.augment,
                      weight_decay=args.weight_decay, resume=args.resume,
                      device=args.device, progress=not args.no_progress,
                      **{k: v for k, v in given.items() if v is not None})
    summary = train(cfg)
    if summary["rank"] == 0:
        b = summary["best"]
        print(f"trained {args.model}/{args.modality}: best validation accuracy {b['val_acc']:.4f} "
              f"(epoch {b['epoch']}) -> {args.out}")
        if summary["backbone"]:
            print(f"backbone: {summary['backbone']['note']}")
    return 0
