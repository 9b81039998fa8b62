"""Frozen BatchNorm for stereo training (RAFT-Stereo and PSMNet both train with it)."""
from __future__ import annotations

from torch import nn


class FreezableBatchNorm:
    """Mixin for an ``nn.Module``: after ``freeze_bn()`` every BatchNorm stays in eval mode (running
    statistics fixed) also across ``train()`` calls; the affine weights stay trainable."""

    _bn_frozen = False

    def freeze_bn(self):
        self._bn_frozen = True
        return self.train(self.training)

    def train(self, mode: bool = True):
        super().train(mode)
        if self._bn_frozen:
            for m in self.modules():
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.eval()
        return self
