"""mela: Multi-Expert Learning Architecture for legged robots on MuJoCo."""

__version__ = "0.1.0"
