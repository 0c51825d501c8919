import sys

from omniservo.cli import main

sys.exit(main())
