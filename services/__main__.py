import sys

from services.app.cli import main

sys.exit(main())
