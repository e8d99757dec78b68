"""A PX4-like MAVLink quadrotor (README.md). Its step modules run compiled when a fresh mypyc
build of them exists (``native.py``); ``NATIVE`` says whether they do."""

from .native import activate

NATIVE = activate(__path__)
