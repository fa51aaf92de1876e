import sys

from drake_skin.cli import main

sys.exit(main())
