"""Fuzzed specs: wrong types, unknown fields and components, negative and huge sizes, deep or self-referring
nesting (as Python data, through ``load_spec``), and malformed files (YAML syntax errors, Python object tags,
bad explicit scalars, deep nesting, alias bombs, empty files, non-UTF-8 bytes) through ``load_spec`` and
``soundact spec validate``. Each case must be a SpecError naming what was wrong; validate reports every file
and writes nothing."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import yaml
from hypothesis import given
from hypothesis import strategies as st

from fuzz.fuzz_common import fuzz, refused, run_cli, snapshot
from helpers import SPECS
from soundact.specs import MAX_DEPTH, SpecError, load_spec

BASE = yaml.safe_load((SPECS / "ours.yaml").read_text())
BASE_TEXT = (SPECS / "ours.yaml").read_text()

# typed fields of the base spec (structure and component params) with the bounds the models give them
INT_FIELDS = [
    "width", "observation.n_obs_steps", "observation.image_size", "observation.audio_rate",
    "observation.audio_channels", "observation.state_dim", "action.dim", "action.horizon", "action.n_action_steps",
    "training.batch_size", "training.epochs", "training.warmup_steps", "training.checkpoint_every",
    "training.val_every", "training.seed", "audio_encoder.params.stft.n_fft", "audio_encoder.params.stft.hop_length",
    "audio_encoder.params.mlp_hidden", "fusion.params.depth", "fusion.params.heads", "head.params.kernel_size",
    "head.params.num_train_timesteps", "head.params.down_dims.0", "head.params.step_embed_dim",
]
FLOAT_FIELDS = ["observation.audio_seconds", "observation.control_rate", "training.lr", "augmentations.0.params.p"]
SECTIONS = ["", "observation", "action", "training", "audio_encoder", "audio_encoder.params",
            "audio_encoder.params.stft", "vision_encoder.params", "fusion.params", "head.params",
            "augmentations.1.params"]
SLOTS = ["audio_encoder", "vision_encoder", "fusion", "head", "augmentations.2"]

NOT_A_NUMBER = st.sampled_from(["abc", "", "twelve", "1,5", [1, 2], {"x": 1}, None])
BAD_INT = st.one_of(
    NOT_A_NUMBER,
    st.integers(max_value=-1),
    st.integers(min_value=10**10, max_value=10**40),  # beyond every bound (1e9 is the largest)
    st.floats(0.1, 1e6).filter(lambda x: x != int(x)),
    st.sampled_from([float("nan"), float("inf"), 1.0e13]),
)
BAD_FLOAT = st.one_of(
    NOT_A_NUMBER,
    st.floats(max_value=-1e-6, allow_infinity=True, allow_nan=False),
    st.floats(min_value=1e4, allow_infinity=True, allow_nan=False),  # beyond 60 s, 1000 Hz, lr 10, p 1
    st.just(float("nan")),
)
KEY = st.from_regex(r"zz[a-z0-9_]{0,10}", fullmatch=True)  # never a field name


@dataclass
class Mutation:
    top: str  # the top-level key it touches (two mutations never share one)
    path: str
    value: Any
    needle: str  # what the error message must contain
    structural: bool = False  # a whole-file refusal: the other problems are not reported with it

    def apply(self, data: dict) -> None:
        *parents, last = self.path.split(".")
        node = data
        for part in parents:
            node = node[int(part)] if isinstance(node, list) else node[part]
        key = int(last) if isinstance(node, list) else last
        if self.value is _DELETE:
            del node[key]
        else:
            node[key] = self.value() if callable(self.value) else self.value


_DELETE = object()


def _top(path: str) -> str:
    return path.split(".")[0]


def _nested(depth: int, kind: str):
    def make():
        x: Any = 1
        for _ in range(depth):
            x = [x] if kind == "list" else {"k": x}
        return x
    return make


def _shared(levels: int):
    """A list of lists sharing references: small in memory, 10**levels values when expanded (an alias bomb)."""
    def make():
        x: Any = [0] * 10
        for _ in range(levels):
            x = [x] * 10
        return x
    return make


def _cycle():
    d: dict = {}
    d["again"] = d
    return d


mutations = st.one_of(
    # a list entry may be named by its index (a type error) or by the list (the list's validator)
    st.builds(lambda p, v: Mutation(_top(p), p, v, p.removesuffix(".0")), st.sampled_from(INT_FIELDS), BAD_INT),
    st.builds(lambda p, v: Mutation(_top(p), p, v, p), st.sampled_from(FLOAT_FIELDS), BAD_FLOAT),
    st.builds(lambda s, k: Mutation(_top(s) or k, f"{s}.{k}" if s else k, 1, f"{s}.{k}" if s else k),
              st.sampled_from(SECTIONS), KEY),
    st.builds(lambda s, k: Mutation(_top(s), f"{s}.name", f"no_such_{k}", f"{s}.name"), st.sampled_from(SLOTS), KEY),
    st.builds(lambda f: Mutation(f, f, _DELETE, f"{f}: required field is missing"),
              st.sampled_from(["name", "fusion", "head"])),
    st.builds(lambda s, v: Mutation(s, s, v, s), st.sampled_from(["observation", "action", "training", "head"]),
              st.sampled_from(["abc", 3, [1, 2], True])),
    st.builds(lambda s, d, kind: Mutation(_top(s), f"{s}.deep", _nested(d, kind), "nested deeper", True),
              st.sampled_from(["head.params", "observation", "augmentations.0.params"]),
              st.integers(MAX_DEPTH, 3000), st.sampled_from(["list", "dict"])),
    st.builds(lambda lv: Mutation("vision_encoder", "vision_encoder.params.bomb", _shared(lv), "too large", True),
              st.integers(5, 25)),  # shallower than MAX_DEPTH: the size is what is refused
    st.just(Mutation("fusion", "fusion.params.loop", _cycle, "nested deeper", True)),
)


@fuzz(120)
@given(st.lists(mutations, min_size=1, max_size=3, unique_by=lambda m: m.top))
def test_a_malformed_spec_is_one_spec_error_naming_every_problem(muts):
    data = copy.deepcopy(BASE)
    for m in muts:
        m.apply(data)
    err = refused(lambda: load_spec(data), f"load_spec with {[m.path for m in muts]}", SpecError)
    text = str(err)
    structural = [m for m in muts if m.structural]
    # a file too deep or too large is refused whole; otherwise every problem is in the one error, the
    # structural ones and the component params' ones alike
    if structural:
        assert any(m.needle in text for m in structural), text
    for m in [] if structural else muts:
        assert m.needle in text, f"{m.path} = {m.value!r:.60}: {m.needle!r} not in\n{text}"


# -- files -------------------------------------------------------------------------------------------------------
BROKEN_TEXTS = [
    "name: [unclosed", "a: b: c", "\tname: x\n", "name: 'unterminated\n", "- a\nb: c\n", "{a: 1", "*undefined_alias",
    "name: x\n  bad: indent\n y: 3\n", "%YAML 9.9\n---\na: 1\n", "a: !!int abc\n", "a: !!float nope\n",
    "a: !!timestamp 2020-13-45\n", "a: !!binary '%%%'\n", "!!python/object/apply:os.system ['echo hi']\n",
    "!!python/object:builtins.dict {}\n", "name: !!python/name:os.system\n", "a: !!python/tuple [1, 2]\n",
    "name: x\x00y\n", "name: x\x07\n", "", "   \n", "# only a comment\n", "---\n", "~\n", "null\n", "42\n", "- a\n- b\n",
    "'text'\n", "&a [*a]\n", "a: &a {b: *a}\n", "<<: 5\n", "[1, 2]: x\n", "? [a]\n: b\n", "name: x\nname: y\nwidth: abc\n",
]
NON_UTF8 = [b"\xff", b"\xfe\xff", b"\xc0\xaf", b"\xed\xa0\x80", b"\x80", b"\xc3\x28", b"\xf8\x88\x80\x80\x80"]
BAD_LINES = [("width: 768", "width: 1.0e13"), ("width: 768", "width: -3"), ("width: 768", "width: [1, 2]"),
             ("image_size: 224", "image_size: -5"), ("horizon: 16", "horizon: 1.0e9"), ("name: ours", "name: ../../x"),
             ("kernel_size: 5", "kernel_size: 4"), ("n_groups: 8", "n_grups: 8"), ("name: paper_attention", "name: nope"),
             ("batch_size: 64", "batch_size: 0"), ("audio_seconds: 2.0", "audio_seconds: .inf"),
             ("lr: 1.0e-4", "lr: .nan")]


def _bomb(levels: int) -> str:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, levels)]
    return "\n".join(lines) + "\n"


def _deep_block(depth: int) -> str:
    return "".join(f"{'  ' * i}k{i}:\n" for i in range(depth)) + f"{'  ' * depth}v: 1\n"


file_contents = st.one_of(
    st.sampled_from(BROKEN_TEXTS).map(str.encode),
    st.tuples(st.sampled_from(NON_UTF8), st.integers(0, len(BASE_TEXT))).map(
        lambda t: BASE_TEXT.encode()[: t[1]] + t[0] + BASE_TEXT.encode()[t[1]:]),
    st.builds(lambda n, o, c: (o * n + "1" + c * n).encode(), st.integers(MAX_DEPTH + 1, 5000),
              st.sampled_from(["[", "{a: "]), st.sampled_from(["]", "}"])),
    st.integers(MAX_DEPTH + 1, 400).map(lambda d: _deep_block(d).encode()),
    st.integers(6, 12).map(lambda n: _bomb(n).encode()),
    st.sampled_from(BAD_LINES).map(lambda r: BASE_TEXT.replace(*r, 1).encode()),
    st.binary(min_size=1, max_size=300),
)


@fuzz(80)
@given(file_contents)
def test_a_malformed_spec_file_is_a_spec_error_naming_the_file(tmp_path_factory, content):
    path = tmp_path_factory.mktemp("spec") / "bad.yaml"
    path.write_bytes(content)
    err = refused(lambda: load_spec(path), f"load_spec of {content[:60]!r}", SpecError)
    assert str(path) in str(err) and "invalid spec" in str(err)


@fuzz(25)
@given(st.lists(file_contents, min_size=1, max_size=3))
def test_spec_validate_reports_every_file_and_writes_nothing(tmp_path_factory, capsys, contents):
    folder = tmp_path_factory.mktemp("validate")
    bad = []
    for i, content in enumerate(contents):
        bad.append(folder / f"bad{i}.yaml")
        bad[-1].write_bytes(content)
    good = [str(SPECS / "ours.yaml"), str(SPECS / "vision_only.yaml")]
    before = snapshot(folder)
    # the good files first and last: a bad file in the middle must not stop the ones after it
    code, out, err = run_cli(["spec", "validate", good[0], *map(str, bad), good[1]], capsys)
    assert code == 1
    assert "Traceback" not in out + err and "unexpected error" not in err, err
    assert out.count("ok  ") == 2 and all(f"ok  {g}" in out for g in good), out
    for p in bad:
        assert f"{p}: invalid spec" in err, err
    assert err.rstrip().endswith(f"{len(bad)} of {len(bad) + 2} spec file(s) invalid")
    assert snapshot(folder) == before  # validate never writes
