"""``flowgrasp datagen``: render a split (``envs.datagen``) on this machine or a Ray cluster.

``flowgrasp datagen --out DIR --num N ... [--backend ray [--ray-address auto|HOST:PORT]]``

The options are ``envs.datagen.DatagenConfig``'s and where the shards are rendered
(``flowgrasp.options.BackendOptions``). ``--backend local`` is ``envs.datagen.run`` as it
was: ``--workers`` processes here. ``--backend ray`` renders each shard on one of
``--workers`` Ray actors (``flowgrasp.eval.ray_pool.RayPool``), which send its arrays back;
this process writes every shard file and the manifest, so the nodes share no disk. A shard
depends only on the config and its index, so both backends write the same split, and the
manifest records the rendering options alone (not the backend), so evaluations that hash
it cannot tell the two apart.

On a cluster every node needs the same flowgrasp installed; an ``--object-set`` file, its
meshes and an explicit ``--cache-dir`` must be at the same paths on every node.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

from envs import datagen
from envs.datagen import DatagenConfig
from flowgrasp.eval.ray_pool import RayPool, session
from flowgrasp.options import BackendOptions


@dataclass(frozen=True)
class DatagenCommandConfig(DatagenConfig, BackendOptions):
    """Options of ``flowgrasp datagen``: the split's (``envs.datagen.DatagenConfig``) and
    where its shards are rendered (``flowgrasp.options.BackendOptions``; ``--workers``
    counts Ray actors with ``--backend ray``)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.check_backend()

    def split_config(self) -> DatagenConfig:
        """The rendering options alone: what the shards and the manifest depend on."""
        names = (f.name for f in dataclasses.fields(DatagenConfig) if f.init)
        return DatagenConfig(**{name: getattr(self, name) for name in names})


def run(cfg: DatagenCommandConfig) -> int:
    """Write the split of ``cfg`` with its backend; returns 0."""
    if cfg.backend == "local":
        return datagen.run(cfg.split_config())
    with session(cfg.ray_address):
        pool = functools.partial(RayPool, describe=_describe)
        return datagen.run(cfg.split_config(), make_pool=pool)


def _describe(job: tuple[DatagenConfig, int, int]) -> str:
    return f"shard {job[1]}, {job[2]} objects"
