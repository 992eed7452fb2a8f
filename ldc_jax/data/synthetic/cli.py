"""The command line of the generator, ``python -m ldc_jax.data.synthetic``: ``main``
parses the flags, builds the ``SyntheticNightConfig`` for the requested size and calls
``write_dataset`` (``--task completion``, the default: ``--num`` samples in the KITTI
depth-completion layout) or ``write_clips`` (``--task estimation``: ``--clips`` clips of
``--frames`` frames in the STEPS/RNW RobotCar layout); a bad size or an unwritable folder
ends as ``PROG: error: ...`` on stderr with exit status 2. (``__main__`` runs it; it lives
here so that the package can re-export ``main`` without importing ``__main__``.)
"""

from __future__ import annotations

from absl import flags

from ldc_jax.cli import parse_command, print_error
from ldc_jax.data.synthetic.clip_dataset import write_clips
from ldc_jax.data.synthetic.config import SyntheticNightConfig
from ldc_jax.data.synthetic.dataset import write_dataset
from ldc_jax.data.synthetic.samples import SPLIT_IDS

PROG = "python -m ldc_jax.data.synthetic"


def main(argv: list[str] | None = None) -> int:
    fv = flags.FlagValues()
    flags.DEFINE_string("out", None, "output folder DIR", flag_values=fv, required=True)
    flags.DEFINE_enum("task", "completion", ["completion", "estimation"],
                      "completion: samples in the KITTI depth-completion layout; estimation: "
                      "clips in the STEPS/RNW RobotCar layout", flag_values=fv)
    flags.DEFINE_integer("num", None, "number of samples (--task completion)", flag_values=fv,
                         lower_bound=0)
    flags.DEFINE_integer("clips", None, "number of clips (--task estimation)", flag_values=fv,
                         lower_bound=0)
    flags.DEFINE_integer("frames", 3, "frames per clip (--task estimation)", flag_values=fv,
                         lower_bound=1)
    flags.DEFINE_enum("split", "train", sorted(SPLIT_IDS), "which split's scenes", flag_values=fv)
    flags.DEFINE_integer("seed", 0, "scene seed", flag_values=fv)
    flags.DEFINE_integer("start", 0, "first sample index (--task completion)", flag_values=fv)
    flags.DEFINE_integer("height", SyntheticNightConfig.height, "image height", flag_values=fv)
    flags.DEFINE_integer("width", SyntheticNightConfig.width, "image width", flag_values=fv)
    flags.DEFINE_float("focal", None, "focal length in pixels (default: 440 at width 576, scaled with it)",
                       flag_values=fv)
    flags.DEFINE_float("darkness", 0.0, "light divided by 2**darkness (1-3: darker; noisier once gain is needed)",
                       flag_values=fv)
    flags.DEFINE_float("noise_scale", 1.0, "multiplies the night camera's shot and read noise", flag_values=fv)
    flags.DEFINE_float("shadow_dropout", 0.0, "share of LiDAR returns dropped where the night image is dark "
                       "(--task completion; the hard split)", flag_values=fv)
    flags.DEFINE_float("shadow_luma", 0.1, "the luma below which a pixel is in shadow", flag_values=fv)
    flags.DEFINE_integer("preview", 4, "samples in preview.png (0: none)", flag_values=fv)
    args = parse_command(PROG, "Write synthetic night street scenes. --task completion (default): the KITTI "
                         "depth-completion layout, DIR/<split>/{image,day,velodyne_raw,groundtruth}/<name>.png "
                         "and preview.png. --task estimation: clips in the STEPS/RNW RobotCar layout, "
                         "DIR/synthetic-{night,day}/{rgb,depth,pose}/<stamp>, intrinsic.npy and "
                         "<split>_split.txt.", fv, argv)
    wanted, other = ("num", "clips") if args.task == "completion" else ("clips", "num")
    if getattr(args, wanted) is None:
        return print_error(PROG, f"--task {args.task} needs --{wanted}", 2)
    if getattr(args, other) is not None:
        return print_error(PROG, f"--{other} belongs to the other task; --task {args.task} takes "
                           f"--{wanted}", 2)
    try:
        extra = {} if args.focal is None else {"focal": args.focal}
        cfg = SyntheticNightConfig.night(args.height, args.width, darkness=args.darkness,
                                         noise_scale=args.noise_scale, shadow_dropout=args.shadow_dropout,
                                         shadow_luma=args.shadow_luma, **extra)
        if args.task == "completion":
            root = write_dataset(args.out, args.num, args.split, args.seed, cfg, args.start,
                                 args.preview)
            print(f"wrote {args.num} samples to {root}")
        else:
            root = write_clips(args.out, args.clips, args.frames, args.split, args.seed, cfg,
                               args.preview > 0)
            print(f"wrote {args.clips} clips of {args.frames} frames to {root}")
    except (ValueError, OSError) as e:
        return print_error(PROG, e, 2)
    return 0
