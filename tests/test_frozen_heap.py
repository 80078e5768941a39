"""runner.frozen_heap: the collector skips the setup's objects during a loop, and gets
them back afterwards, also when the loop raises."""

from __future__ import annotations

import gc

import pytest

from cclik_drake.runner import frozen_heap


def test_frozen_heap_freezes_what_exists_and_unfreezes_it_after():
    gc.unfreeze()
    kept = [object() for _ in range(10)]
    with frozen_heap():
        assert gc.get_freeze_count() >= len(kept)
        gc.collect()  # still runs, on what is not frozen
    assert gc.get_freeze_count() == 0
    with pytest.raises(KeyboardInterrupt), frozen_heap():
        raise KeyboardInterrupt
    assert gc.get_freeze_count() == 0
