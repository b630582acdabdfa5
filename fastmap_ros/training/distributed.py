"""Data-parallel training under torchrun: one process per rank, gradients averaged by
DistributedDataParallel (gloo on CPU, nccl on GPU), checkpoints and logs from rank 0 only.

`python -m fastmap_ros train ...` runs unchanged as one process; under
`torchrun --nproc_per_node N -m fastmap_ros train ...` (RANK, WORLD_SIZE and LOCAL_RANK set) every
rank draws the same global batch and takes its own rows of it (shard()), so N processes follow the
same schedule over the same global batches as one process would.
"""
import os

import torch
import torch.distributed as tdist


class Ranks:
    """This process's place in the run: rank, world size, whether it writes checkpoints and logs."""

    def __init__(self):
        self.world = int(os.environ.get('WORLD_SIZE', '1'))
        self.rank = int(os.environ.get('RANK', '0'))
        self.local_rank = int(os.environ.get('LOCAL_RANK', '0'))
        if self.world > 1 and not tdist.is_initialized():
            cuda = torch.cuda.is_available()
            if cuda:
                torch.cuda.set_device(self.local_rank)
            tdist.init_process_group('nccl' if cuda else 'gloo')

    @property
    def main(self) -> bool:
        """Rank 0: the one that validates, logs and writes checkpoints."""
        return self.rank == 0

    def wrap(self, module: torch.nn.Module) -> torch.nn.Module:
        """The module as trained: DistributedDataParallel over the ranks, itself alone."""
        if self.world == 1:
            return module
        return torch.nn.parallel.DistributedDataParallel(module)

    def shard(self, n: int) -> slice:
        """This rank's rows of a global batch of n rows (n a multiple of the world size)."""
        if n % self.world:
            raise ValueError(f'a global batch of {n} does not split over {self.world} ranks')
        per = n // self.world
        return slice(self.rank * per, (self.rank + 1) * per)

    def barrier(self):
        if self.world > 1:
            tdist.barrier()


def close():
    """Leave the process group (at the end of a run under torchrun; nothing otherwise)."""
    if tdist.is_initialized():
        tdist.destroy_process_group()
