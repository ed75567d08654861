"""nistbench: symbolic state estimation for contact-rich robot insertion on the NIST Assembly Task Board 1."""

__version__ = "0.1.0"
