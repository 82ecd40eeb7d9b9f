import numpy as np

from dreamjax import bench
from dreamjax.model.dreaming import ModelConfig


def test_conv_macs_counts_only_taps_inside_the_map():
    assert bench.conv_macs(3, 1, 1, 2, same=True) == 16  # 4 outputs x 4 taps on a 2x2 map
    assert bench.conv_macs(3, 1, 1, 3, same=True) == 49  # 3x3 map: 4*4 + 4*6 + 9
    assert bench.conv_macs(1, 2, 5, 4, same=True) == 16 * 10
    assert bench.conv_macs(2, 3, 4, 2, same=False) == 4 * 12


def test_transition_flops_of_the_paper_model():
    # F alone: 2 * 4 * (4 * 320 * 512 + 512 * 512 + 4 * 512 * 256 + 256 * 256) = 12.06 MFLOP
    f = 2 * 4 * (4 * 320 * 512 + 512 * 512 + 4 * 512 * 256 + 256 * 256)
    total = bench.transition_flops(ModelConfig())
    assert f < total < f * 1.03
    assert np.isclose(total / 1e6, 12.2, atol=0.1)
    narrow = bench.transition_flops(ModelConfig(transition_channels=(64, 32, 16)))
    f_narrow = 2 * 4 * (4 * 320 * 64 + 64 * 32 + 4 * 32 * 16 + 16 * 256)
    assert np.isclose(total - narrow, f - f_narrow)  # F's widths come from the config
