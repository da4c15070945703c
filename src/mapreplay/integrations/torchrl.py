"""TorchRL plug-in (``pip install "mapreplay[torchrl]"``): the project's memories in TorchRL's idiom.

- :class:`ReservoirWriter` and :class:`CoverageWriter`: the row memories' choice of which row to
  overwrite, as TorchRL ``Writer``\\ s over any storage (``LazyTensorStorage``,
  ``LazyMemmapStorage``), with any sampler (``PrioritizedSampler`` included): the same rows as
  :class:`mapreplay.ReservoirReplay` / :class:`mapreplay.CoverageReplay` keep for the same seed
  and stream (:mod:`~mapreplay.integrations.torchrl_writers`);
- :class:`GWRReplayBuffer`: the map (GWR-R) as a ``torchrl.data.ReplayBuffer`` subclass that takes
  a collector's batches and gives ``TD3Loss`` and ``SACLoss`` their TensorDicts
  (:mod:`~mapreplay.integrations.torchrl_buffer`).

The one line that changes in a TorchRL script::

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1_000_000), batch_size=256)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1_000_000), batch_size=256,
                                writer=ReservoirWriter(seed=0))          # or CoverageWriter()
    rb = GWRReplayBuffer(batch_size=256, activation_threshold=0.95)     # or the map

``docs/torchrl.md`` says what each keeps and what the map cannot do that a row buffer can.
"""

from mapreplay.integrations.torchrl_buffer import GWRReplayBuffer
from mapreplay.integrations.torchrl_writers import CoverageWriter, ReservoirWriter

__all__ = ["CoverageWriter", "GWRReplayBuffer", "ReservoirWriter"]
