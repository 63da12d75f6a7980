import signal
import sys

from .cli import _sigterm, main

signal.signal(signal.SIGTERM, _sigterm)
sys.exit(main())
