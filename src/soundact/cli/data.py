"""``soundact data verify|import-lerobot|export-lerobot|export-dp``: check a store; bridges to LeRobot v3.0 and Diffusion Policy."""

from __future__ import annotations

from . import CliError
from .flags import COUNT, float_in, int_in


def _import_lerobot(args) -> int:
    from ..data.bridges.lerobot import import_lerobot

    store = import_lerobot(
        args.root, args.out, audio_dir=args.audio_dir, audio_pattern=args.audio_pattern, audio_offset=args.audio_offset,
        image_key=args.image_key, state_key=args.state_key, action_key=args.action_key, overwrite=args.overwrite,
    )
    src = store.meta.get("imported_from", {})
    print(f"{store.path}: {store.num_episodes} episodes, {store.num_steps} steps, images from {src.get('image_key')!r}, "
          f"audio {store.audio_channels} ch at {store.audio_rate} Hz")
    return 0


def _export_lerobot(args) -> int:
    from ..data.bridges.lerobot import export_lerobot

    if args.crf is not None and args.crf < 0:
        raise CliError(f"--crf must be >= 0, got {args.crf}")
    out = export_lerobot(
        args.store, args.out, image_key=args.image_key, state_key=args.state_key, action_key=args.action_key,
        video=False if args.images else None, codec=args.codec, pix_fmt=args.pix_fmt, crf=args.crf,
        audio_format=args.audio_format, task=args.task, robot_type=args.robot_type, overwrite=args.overwrite,
    )
    import json

    info = json.loads((out / "meta" / "info.json").read_text())
    kind = info["features"][args.image_key]["dtype"]
    how = "mp4 video" if kind == "video" else "PNG frames in the parquet files"
    print(f"{out}: LeRobot v3.0, {info['total_episodes']} episodes, {info['total_frames']} frames; images as {how}; "
          f"audio as {info['audio']['path']}")
    return 0


def _export_dp(args) -> int:
    from ..data.bridges.diffusion_policy import export_diffusion_policy

    out = export_diffusion_policy(
        args.store, args.out, image_key=args.image_key, state_key=args.state_key, action_key=args.action_key,
        audio_prefix=args.audio_prefix, samples_per_step=args.samples_per_step, overwrite=args.overwrite,
    )
    print(f"{out}: Diffusion Policy replay buffer (zarr v2)")
    return 0


def _verify(args) -> int:
    from ..data.identity import dataset_identity
    from ..data.store import EpisodeStore

    store = EpisodeStore.open(args.store)
    store.verify(decode=not args.no_decode, silent_audio=args.silent_audio)
    print(f"{store.path}: ok: {store.num_episodes} episodes, {store.num_steps} steps, audio {store.audio_channels} ch "
          f"at {store.audio_rate} Hz; every rule of the format holds")
    summed = sum(store.episode_checksums(i) is not None for i in range(store.num_episodes))
    if args.no_decode:
        print("checksums: not compared (--no-decode reads no data)")
    elif summed == store.num_episodes:
        print(f"checksums: all {summed} episodes match what was written")
    else:
        print(f"checksums: {summed} of {store.num_episodes} episodes have them and match; the others were written "
              "before soundact kept checksums, so only the rules above were checked for them")
    # the identity a run records in run.json: the same data on any machine gives the same digest
    print(f"digest {dataset_identity(store)['digest']}")
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("data", help="datasets: verify a store; import from / export to LeRobot v3.0, export to Diffusion Policy")
    s = p.add_subparsers(dest="data_command", required=True)

    v = s.add_parser("verify", help="check a soundact store against every rule of its format (what training checks first)")
    v.add_argument("store", help="the soundact store (zarr folder)")
    v.add_argument("--no-decode", action="store_true", help="check chunk files exist without decoding them (faster)")
    v.add_argument("--silent-audio", action="store_true", help="allow episodes whose audio is all zeros")
    v.set_defaults(func=_verify)

    i = s.add_parser("import-lerobot", help="a LeRobotDataset (v3.0 folder) plus per-episode WAV files -> a soundact store")
    i.add_argument("root", help="the LeRobot dataset folder (holding meta/info.json)")
    i.add_argument("--out", required=True, help="the new soundact store (zarr folder)")
    i.add_argument("--audio-dir", help="folder of one WAV per episode (not needed for a dataset soundact exported)")
    i.add_argument("--audio-pattern", default=None,
                   help="file name pattern inside --audio-dir (default episode_{episode_index:06d}.wav)")
    i.add_argument("--audio-offset", type=float_in(-3600, 3600), default=None,
                   help="seconds of episode time at which each WAV's first sample was recorded (default 0; a dataset "
                        "soundact exported keeps its own per-frame audio index, which an offset replaces)")
    i.add_argument("--image-key", help="the camera feature (default: the first observation.images.* feature)")
    i.add_argument("--state-key", default="observation.state", help="the state feature (default observation.state)")
    i.add_argument("--action-key", default="action", help="the action feature (default action)")
    i.add_argument("--overwrite", action="store_true", help="replace an existing store at --out")
    i.set_defaults(func=_import_lerobot)

    e = s.add_parser("export-lerobot", help="a soundact store -> a LeRobotDataset v3.0 folder, audio as WAV files")
    e.add_argument("store", help="the soundact store")
    e.add_argument("out", help="the new LeRobot dataset folder")
    e.add_argument("--image-key", default="observation.images.wrist", help="camera feature name (default %(default)s)")
    e.add_argument("--state-key", default="observation.state", help="default %(default)s")
    e.add_argument("--action-key", default="action", help="default %(default)s")
    e.add_argument("--images", action="store_true",
                   help="PNG frames in the parquet files (lossless) instead of mp4 (the default when PyAV is installed)")
    e.add_argument("--codec", default="libx264", help="video encoder (default libx264; LeRobot's own is libsvtav1)")
    e.add_argument("--pix-fmt", default="yuv420p", help="video pixel format (default yuv420p; yuv444p keeps colour detail)")
    e.add_argument("--crf", type=int_in(0, 63), default=18, help="video quality, lower is better (default 18; 0 is near lossless)")
    e.add_argument("--audio-format", choices=("float32", "int16"), default="float32", help="WAV sample format")
    e.add_argument("--task", help="task text of every episode (default: the store's meta 'task', else its folder name)")
    e.add_argument("--robot-type", help="info.json robot_type (default null)")
    e.add_argument("--overwrite", action="store_true", help="replace an existing LeRobot dataset at OUT")
    e.set_defaults(func=_export_lerobot)

    d = s.add_parser("export-dp", help="a soundact store -> a Diffusion Policy replay buffer (zarr v2, ManiWAV audio)")
    d.add_argument("store", help="the soundact store")
    d.add_argument("out", help="the new replay buffer folder (e.g. demos_dp.zarr)")
    d.add_argument("--image-key", default="img", help="image array name (default img; ManiWAV uses camera0_rgb)")
    d.add_argument("--state-key", default="state", help="default %(default)s")
    d.add_argument("--action-key", default="action", help="default %(default)s")
    d.add_argument("--audio-prefix", default="mic_", help="per-channel audio arrays <prefix>0, <prefix>1, ... (default mic_)")
    d.add_argument("--samples-per-step", type=COUNT, help="audio samples per row (default audio rate / control rate)")
    d.add_argument("--overwrite", action="store_true", help="replace an existing replay buffer at OUT")
    d.set_defaults(func=_export_dp)
