import numpy as np
import pytest

from sim.metrics import average_precision, success


def test_average_precision_known_values():
    assert average_precision([0.9, 0.8, 0.1], [1, 1, 0]) == 1.0
    assert average_precision([0.1, 0.8, 0.9], [1, 1, 0]) == pytest.approx((1 / 2 + 2 / 3) / 2)
    assert np.isnan(average_precision([0.1, 0.2], [0, 0]))
    with pytest.raises(ValueError):
        average_precision([0.1], [1, 0])


def test_success_rule():
    assert success([0, 3, 4]).tolist() == [True, True, False]


def test_average_precision_groups_ties():
    # one tie group holding everything: AP is the positive rate, whatever the input order
    assert average_precision([0.5] * 4, [1, 0, 0, 1]) == pytest.approx(0.5)
    assert average_precision([0.5] * 4, [0, 0, 1, 1]) == pytest.approx(0.5)
