"""mjx_irl: inverse RL for dexterous Adroit hand manipulation on MuJoCo MJX."""

__version__ = "0.1.0"
