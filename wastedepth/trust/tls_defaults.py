"""The names and defaults of the TLS deployment, importable without ``cryptography`` (the
``secure`` extra), so that ``wastedepth --help`` and ``certs --help`` work on a plain install."""

ROLES = ("router", "robot", "ingest", "fusion", "detector", "client", "recorder")
# A robot's services with a certificate each (its name is the robot's): their files are
# ``<role>-<robot>.pem``/``.key``, so that one folder holds both beside the robot's ``<robot>.pem``.
ROBOT_SERVICES = ("ingest", "fusion")
ROUTER = "router"  # the one role whose certificate names hosts and may serve TLS
DEFAULT_HOSTS = ("localhost", "127.0.0.1")
CA_DAYS = 3650
CERT_DAYS = 825
DEFAULT_TLS_ENDPOINT = "tls/127.0.0.1:7447"
