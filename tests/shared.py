"""Where the tests find the real files nobody here made: ``../shared/data`` beside the checkout.

Tests that read them carry ``@pytest.mark.shared_data``; when the folder is missing such a test fails
(CI has the folder, so a missing one is a broken set-up, not a reason to pass). Set
``PTC_ALLOW_MISSING_SHARED=1`` to skip them instead on a machine that really has no copy.
"""

from pathlib import Path

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
