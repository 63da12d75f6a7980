import signal
import sys

from .cli import _sigterm, main
from .runner import on_sigint

signal.signal(signal.SIGTERM, _sigterm)
if hasattr(signal, "SIGXFSZ"):   # a file-size limit (ulimit -f): an OSError naming the file, not a kill
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
signal.signal(signal.SIGINT, on_sigint)
sys.exit(main())
