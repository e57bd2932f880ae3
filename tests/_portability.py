"""What ``make test-portability`` varies that a test reads: the workers of the pipeline tests.

``DRUMPIV_TEST_JOBS`` (default 1) is the ``--jobs`` of the end-to-end tests whose result must not
depend on it (the tests that compare serial and parallel runs set their own).
"""

import os

JOBS = int(os.environ.get("DRUMPIV_TEST_JOBS", "1"))
