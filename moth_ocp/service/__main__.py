"""``python -m moth_ocp.service DATA_DIR JOB_ID``: one dataset job process (see ``_jobs.py``)."""

import sys

from ._jobs import main

sys.exit(main())
