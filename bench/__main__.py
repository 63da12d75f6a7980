import signal
import sys

from .cli import _sigterm, main
from .runner import on_sigint

signal.signal(signal.SIGTERM, _sigterm)
signal.signal(signal.SIGINT, on_sigint)
sys.exit(main())
