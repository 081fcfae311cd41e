"""``python -m codegen``: derive, emit C, compile, write the manifest."""

import sys

from codegen.build import main

sys.exit(main())
