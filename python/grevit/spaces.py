"""Observation and action spaces of grevit's environments.

With Gymnasium installed these are gymnasium.spaces objects. Without it (Debian 12 has no
python3-gymnasium package) they are the small classes below, with the same attribute names
(shape, dtype, low, high, n, spaces) and sample() / contains().
"""
import numpy as np

try:  # pragma: no cover - depends on the machine
    from gymnasium.spaces import Box, Dict, Discrete  # noqa: F401
    GYMNASIUM = True
except ImportError:
    GYMNASIUM = False

    class Box:
        """Values in [low, high] of a fixed shape and dtype."""

        def __init__(self, low, high, shape, dtype):
            """low, high: the bounds (inclusive) of every value; shape: a tuple; dtype: a numpy dtype."""
            self.shape = tuple(shape)
            self.dtype = np.dtype(dtype)
            self.low = np.full(self.shape, low, dtype=self.dtype)
            self.high = np.full(self.shape, high, dtype=self.dtype)
            self._rng = None  # made at the first sample() unless seeded, as Gymnasium's np_random

        def seed(self, seed=None):
            """Seeds sample()'s random generator (None: fresh entropy)."""
            self._rng = np.random.default_rng(seed)

        def sample(self):
            """A uniform array of the space's shape and dtype, each value in [low, high]."""
            if self._rng is None:
                self.seed()
            return self._rng.integers(self.low, self.high, endpoint=True, dtype=self.dtype)

        def contains(self, x):
            """Whether x has the space's shape and every value lies in [low, high]."""
            x = np.asarray(x)
            return x.shape == self.shape and bool(np.all(x >= self.low) and np.all(x <= self.high))

        def __repr__(self):
            return "Box(%s, %s, %s, %s)" % (self.low.min(), self.high.max(), self.shape, self.dtype)

    class Discrete:
        """The integers 0 .. n-1."""

        def __init__(self, n):
            """n: how many actions (0 .. n-1)."""
            self.n = int(n)
            self.shape = ()
            self.dtype = np.dtype(np.int64)
            self._rng = None  # made at the first sample() unless seeded, as Gymnasium's np_random

        def seed(self, seed=None):
            """Seeds sample()'s random generator (None: fresh entropy)."""
            self._rng = np.random.default_rng(seed)

        def sample(self, mask=None):
            """A uniform action; with a 0/1 mask (info["action_mask"]) a uniform feasible one."""
            if self._rng is None:
                self.seed()
            if mask is None:
                return int(self._rng.integers(self.n))
            allowed = np.flatnonzero(mask)
            if allowed.size == 0:
                raise ValueError("Discrete.sample: the mask allows no action")
            return int(self._rng.choice(allowed))

        def contains(self, x):
            """Whether x is an integer in 0 .. n-1."""
            return isinstance(x, (int, np.integer)) and 0 <= int(x) < self.n

        def __repr__(self):
            return "Discrete(%d)" % self.n

    class Dict:
        """A dictionary of named spaces."""

        def __init__(self, spaces):
            """spaces: a mapping from names to spaces."""
            self.spaces = dict(spaces)

        def __getitem__(self, key):
            return self.spaces[key]

        def seed(self, seed=None):
            """Seeds every member space (the i-th with seed + i, so they draw different streams)."""
            for i, s in enumerate(self.spaces.values()):
                s.seed(None if seed is None else seed + i)

        def sample(self):
            """A dictionary of one sample of every member space."""
            return {k: s.sample() for k, s in self.spaces.items()}

        def contains(self, x):
            """Whether x has exactly the space's keys and each member space contains its value."""
            return set(x) == set(self.spaces) and all(s.contains(x[k]) for k, s in self.spaces.items())

        def __repr__(self):
            return "Dict(%s)" % ", ".join("%s: %r" % kv for kv in self.spaces.items())
