"""The sampling language: how a field of a scenario is drawn, and a set of paired samples.

`dar sweep --vary`, `dar tune --param` and `--vary`, and the Gymnasium environment's `vary`
all speak it (one home). A SPEC is FIELD=KIND:ARGS:

- uniform:a:b (a < b, b - a finite), normal:mu:sigma (sigma >= 0), loguniform:a:b (0 < a < b);
- grid:a:b:n: n values from a to b (np.linspace), given to the samples in turn (sample i gets
  value i mod n), computed for the samples alone, however large n is;
- choice:x,y,z: TOML values, drawn uniformly;
- int:a:b: whole numbers a <= b (dar tune's search spaces only; a sweep refuses it).

Samples (draw_samples) are drawn up front as arrays, each field in turn from one generator
seeded by the seed, and each sample gets its own seed spawned from it (SeedSequence): the same
arguments give the same samples, and a sample's Scenario is built only when it is asked for.
Varying robot.* changes the plant alone, as --set does (loop.scenario.with_overrides); vary
nominal.* for the controllers' belief. Bad input is a SamplingError in one line.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import DarError
from .scenario import Scenario, ScenarioError, with_overrides

SPEC_KINDS = ("uniform", "normal", "loguniform", "grid", "choice")
# The most samples a sweep takes: its draws are held as arrays (8 bytes a sample and field) and
# its table is assembled in memory at the end.
MAX_SAMPLES = 10_000_000
# Samples built before any work to find a valid one: none valid is bad input (an unknown field,
# a distribution with no valid draw), refused before anything is written.
CHECKED_SAMPLES = 1000


class SamplingError(DarError):
    """A SPEC, a set of samples or a seed that cannot be drawn; the message is one line."""


@dataclasses.dataclass(frozen=True)
class Spec:
    """How one field is drawn."""

    field: str
    kind: str
    args: tuple

    def describe(self) -> list:
        """[field, kind, [args]]: the spec as a sweep's or study's identity and marker record it."""
        return [self.field, self.kind, list(self.args)]

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n draws as an array: the values (floats), or for choice the indexes of the values picked
        (value(draws, i) gives sample i's value). A grid's values are computed for the n samples
        alone, as np.linspace(a, b, n_grid) gives them, however many values the grid has."""
        a = self.args
        if self.kind == "uniform":
            return rng.uniform(a[0], a[1], n)
        if self.kind == "normal":
            return rng.normal(a[0], a[1], n)
        if self.kind == "loguniform":
            return np.exp(rng.uniform(math.log(a[0]), math.log(a[1]), n))
        if self.kind == "grid":
            return _grid(a[0], a[1], int(a[2]), n)
        if self.kind == "int":  # dar tune's integer ranges (a sweep refuses int: specs)
            return rng.integers(a[0], a[1] + 1, n)
        return rng.integers(0, len(a), n)

    def value(self, draws: np.ndarray, i: int) -> Any:
        """Sample i's value from draw()'s array."""
        if self.kind == "choice":
            return self.args[int(draws[i])]
        return int(draws[i]) if self.kind == "int" else float(draws[i])


def _grid(start: float, stop: float, count: int, n: int) -> np.ndarray:
    """np.linspace(start, stop, count)[i % count] for i < n, bit for bit, without the count values."""
    if count == 1:
        return np.full(n, float(start))
    k = np.arange(n) % count if count <= n else np.arange(n)  # count may be past int64
    step = (stop - start) / (count - 1)
    values = k.astype(float) * step + start if step != 0 else np.full(n, float(start))
    if count <= n:
        values[k == count - 1] = stop  # linspace ends exactly on stop
    return values


def parse_vary(text: str) -> Spec:
    """FIELD=SPEC, e.g. robot.payload_mass=uniform:1:3; SamplingError naming what is wrong."""
    return parse_spec(text)


def parse_spec(
    text: str,
    option: str = "--vary",
    kinds: Sequence[str] = SPEC_KINDS,
    refused: dict[str, str] | None = None,
) -> Spec:
    """FIELD=SPEC of one of `kinds` (`int:a:b` among them: whole a <= b), the errors naming
    `option`; a kind in `refused` gets its line (why it is not accepted here)."""
    field, sep, spec = text.partition("=")
    field, spec = field.strip(), spec.strip()
    if not sep or not field or not spec:
        raise SamplingError(f"{option} {text!r}: expected FIELD=SPEC, e.g. robot.payload_mass=uniform:1.5:3")
    kind, _, rest = spec.partition(":")
    if refused and kind in refused:
        raise SamplingError(f"{option} {field}: {refused[kind]}; use one of {', '.join(kinds)}")
    if kind not in kinds:
        raise SamplingError(f"{option} {field}: unknown distribution {kind!r}; use one of {', '.join(kinds)}")
    if kind == "choice":
        try:
            values = tomllib.loads(f"v = [{rest}]")["v"]
        except tomllib.TOMLDecodeError as exc:
            raise SamplingError(f"{option} {field}: cannot read choice:{rest} ({exc})") from None
        except RecursionError:
            raise SamplingError(f"{option} {field}: choice value nested too deeply") from None
        if not values:
            raise SamplingError(f"{option} {field}: choice needs at least one value")
        return Spec(field, kind, tuple(values))
    parts = rest.split(":")
    want = 3 if kind == "grid" else 2
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        numbers = []
    if len(numbers) != want or not all(math.isfinite(x) for x in numbers):
        shape = {"grid": "grid:a:b:n", "normal": "normal:mu:sigma"}.get(kind, f"{kind}:a:b")
        raise SamplingError(f"{option} {field}: expected {shape} with finite numbers, got {spec!r}")
    if kind in ("uniform", "loguniform") and not numbers[0] < numbers[1]:
        raise SamplingError(f"{option} {field}: {kind} needs a < b, got {spec!r}")
    if kind == "uniform" and not math.isfinite(numbers[1] - numbers[0]):
        raise SamplingError(f"{option} {field}: uniform needs b - a finite (at most 1.8e308), got {spec!r}")
    if kind == "loguniform" and numbers[0] <= 0:
        raise SamplingError(f"{option} {field}: loguniform needs a > 0, got {spec!r}")
    if kind == "normal" and numbers[1] < 0:
        raise SamplingError(f"{option} {field}: normal needs sigma >= 0, got {spec!r}")
    if kind == "grid" and (numbers[2] < 1 or numbers[2] != int(numbers[2])):
        raise SamplingError(f"{option} {field}: grid needs a whole n >= 1, got {spec!r}")
    if kind == "int":
        if not all(x == int(x) for x in numbers) or not numbers[0] <= numbers[1]:
            raise SamplingError(f"{option} {field}: int needs whole numbers a <= b, got {spec!r}")
        return Spec(field, kind, tuple(int(x) for x in numbers))
    return Spec(field, kind, tuple(numbers))


@dataclasses.dataclass(frozen=True)
class Sample:
    """One perturbed plant: its index, drawn values and seed; scenario None when invalid."""

    index: int
    values: dict[str, Any]
    seed: int
    scenario: Scenario | None
    error: str = ""


class Samples(Sequence[Sample]):
    """The sweep's samples, drawn but not built: the values of every sample are arrays drawn up
    front (each field in turn from one generator seeded by `seed`, a few bytes a sample), and
    sample i's seed and Scenario are made only when sample i is asked for, so a chunk costs its
    own samples alone. samples[i] and samples[a:b] give Sample objects."""

    def __init__(self, base: Scenario, specs: Sequence[Spec], count: int, seed: int):
        self.base, self.specs, self.count, self.seed = base, list(specs), count, seed
        rng = np.random.default_rng(seed)
        self.columns = [s.draw(rng, count) for s in self.specs]

    def __len__(self) -> int:
        return self.count

    def values(self, i: int) -> dict[str, Any]:
        return {s.field: s.value(col, i) for s, col in zip(self.specs, self.columns, strict=True)}

    def seed_of(self, i: int) -> int:
        """Sample i's seed: the i-th child of SeedSequence(seed), as SeedSequence.spawn gives it."""
        return int(np.random.SeedSequence(self.seed, spawn_key=(i,)).generate_state(1)[0])

    def _sample(self, i: int) -> Sample:
        values, seed = self.values(i), self.seed_of(i)
        try:
            return Sample(i, values, seed, drawn_scenario(self.base, values, seed))
        except ScenarioError as exc:
            return Sample(i, values, seed, None, str(exc))

    def __getitem__(self, i):  # type: ignore[override]
        if isinstance(i, slice):
            return [self._sample(j) for j in range(*i.indices(self.count))]
        if not -self.count <= i < self.count:
            raise IndexError(i)
        return self._sample(i % self.count)


def drawn_scenario(base: Scenario, values: dict[str, Any], seed: int) -> Scenario:
    """base with a sample's drawn values and its seed; robot.* perturbs the plant alone (the
    controllers keep their belief), as --set does. ScenarioError if the result is invalid."""
    assignments = [f"{f}={json.dumps(v)}" for f, v in values.items()]
    return with_overrides(base, [*assignments, f"seed={seed}"])


def draw_samples(base: Scenario, specs: Sequence[Spec], samples: int, seed: int) -> Samples:
    """The sweep's samples (Samples: drawn now, each built when asked for): each field drawn in
    turn from one generator seeded by `seed`, and a seed per sample spawned from it. The same
    arguments give the same samples. SamplingError for bad arguments, and when none of the first
    CHECKED_SAMPLES samples makes a valid scenario (an unknown field, a distribution with no
    valid draw)."""
    if samples < 1:
        raise SamplingError(f"--samples: must be >= 1, got {samples}")
    if samples > MAX_SAMPLES:
        raise SamplingError(
            f"--samples: at most {MAX_SAMPLES:,} (a sweep's table is assembled in memory), got {samples:,}"
        )
    if seed < 0:
        raise SamplingError(f"--seed: must be >= 0, got {seed}")
    fields = [s.field for s in specs]
    if len(set(fields)) != len(fields):
        raise SamplingError(f"--vary: a field is given twice ({', '.join(fields)})")
    if "seed" in fields:  # each sample's seed is spawned from --seed: a drawn one would be lost
        raise SamplingError(
            "--vary seed: cannot be varied; every sample gets its own seed spawned from --seed "
            "(results.csv's seed column), so give --seed to draw other seeds"
        )
    out = Samples(base, specs, samples, seed)
    first = None
    for i in range(min(samples, CHECKED_SAMPLES)):
        sample = out[i]
        first = first or sample
        if sample.scenario is not None:
            return out
    some = (
        "every sample is" if samples <= CHECKED_SAMPLES else f"each of the first {CHECKED_SAMPLES} samples is"
    )
    raise SamplingError(f"--vary: {some} an invalid scenario, e.g. sample 0: {first.error}")
