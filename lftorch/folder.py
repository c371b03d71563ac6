"""Batched translation of a whole folder of light fields (``lftorch translate-folder``).

One pass: discover the integral images under ``in_dir``, take this process's shard (under ``torchrun``,
``RANK``/``WORLD_SIZE`` pick it through :class:`~torch.utils.data.distributed.DistributedSampler`), skip the
ones whose output is already complete, load the rest through a :class:`~torch.utils.data.DataLoader`
(``workers`` processes), translate them in batches onto ``dst`` and write each atomically as
``out_dir/<same relative path>`` with its frame beside it. A file that fails is reported and skipped; the
others finish.

Sharding happens before the skip, on the full sorted list, so ranks never disagree about who owns a file
however far each has got; the repeats ``DistributedSampler`` pads shards with are dropped, so every file
belongs to exactly one rank.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch.utils.data import DataLoader, Subset
from torch.utils.data.distributed import DistributedSampler

from . import io
from .data import LightFieldFolder
from .frame import Frame
from .translation import translate

__all__ = ["translate_folder", "FolderReport", "shard_from_env"]


@dataclass
class FolderReport:
    translated: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)


def shard_from_env() -> tuple[int, int]:
    """``(rank, world_size)`` as ``torchrun`` sets them (``(0, 1)`` outside it)."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def _output_for(path: Path, in_dir: Path, out_dir: Path, ext: str | None) -> Path:
    out = out_dir / path.relative_to(in_dir)
    return out.with_suffix(ext) if ext else out


def _complete(out: Path) -> bool:
    # the frame is written after the image, so both present means the output is whole
    return out.is_file() and io.frame_path(out).is_file()


def translate_folder(in_dir: str | os.PathLike, out_dir: str | os.PathLike, dst: Frame, *, mode: str = "bilinear",
                     batch: int = 4, workers: int = 0, ext: str | None = None, rank: int | None = None,
                     world_size: int | None = None, progress: bool = True) -> FolderReport:
    """Translate every integral image under ``in_dir`` onto ``dst``; see the module's docstring."""
    in_dir, out_dir = Path(in_dir), Path(out_dir)
    env_rank, env_world = shard_from_env()
    rank = env_rank if rank is None else rank
    world_size = env_world if world_size is None else world_size
    dataset = LightFieldFolder(in_dir, on_error="return")
    mine = list(DistributedSampler(dataset, num_replicas=world_size, rank=rank, shuffle=False))
    # The sampler pads the shards to equal length by repeating files from the start; the k-th index of this
    # rank sits at position rank + k·world_size of the padded list, past len(dataset) for a repeat.
    mine = [index for k, index in enumerate(mine) if rank + k * world_size < len(dataset)]
    report = FolderReport()
    pending = []
    for index in mine:
        if _complete(_output_for(dataset.files[index], in_dir, out_dir, ext)):
            report.skipped.append(str(dataset.files[index]))
        else:
            pending.append(index)
    loader = DataLoader(Subset(dataset, pending), batch_size=batch, num_workers=workers, collate_fn=list)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(pending), desc=f"translate-folder [{rank}/{world_size}]" if world_size > 1 else
                   "translate-folder", unit="lf")
    for items in loader:
        for item in items:
            if "error" in item:
                report.failed[item["path"]] = item["error"]
        groups: dict[tuple, list[dict]] = {}
        for item in items:
            if "error" not in item:
                groups.setdefault((item["frame"], tuple(item["lf"].shape)), []).append(item)
        for (src, _), group in groups.items():
            outs = translate(torch.stack([item["lf"] for item in group]), src, dst, mode=mode)
            for item, lf in zip(group, outs):
                target = _output_for(Path(item["path"]), in_dir, out_dir, ext)
                try:
                    io.write_light_field(target, lf, dst)
                    report.translated.append(item["path"])
                except (OSError, ValueError) as exc:
                    report.failed[item["path"]] = str(exc)
        if bar is not None:
            bar.update(len(items))
    if bar is not None:
        bar.close()
    return report
