"""``policy_kwargs`` strings from YAML and ``-params``, parsed without running code.

rl_zoo3 ``eval``s these strings, so a shared hyperparameter file (or a pasted ``-params``) can
run anything, e.g. ``__import__('pathlib').Path('pwned').touch()``. Here the string is parsed
with :mod:`ast` and only this is accepted:

- literals: numbers, strings, booleans, None, and lists, tuples and dicts of them;
- ``dict(key=value, ...)``;
- the classes named in :data:`ALLOWED`, e.g. ``th.optim.Adam`` or ``nn.ReLU`` (``torch.`` and
  ``th.nn.`` spellings too).

Anything else is a :class:`~affnav_sb3.models.UsageError` naming the offending part.
"""

from __future__ import annotations

import ast
from typing import Any

from affnav_sb3.models import UsageError

#: The torch classes a policy_kwargs string may name: optimizers and activations.
ALLOWED = {
    "optim": ("Adam", "AdamW", "RMSprop", "SGD"),
    "nn": ("ReLU", "Tanh", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid"),
}


def _allowed(dotted: str) -> Any:
    import torch as th

    for prefix in ("torch.", "th."):
        if dotted.startswith(prefix):
            dotted = dotted[len(prefix) :]
    module, _, name = dotted.rpartition(".")
    if name in ALLOWED.get(module, ()):
        return getattr(th.optim if module == "optim" else th.nn, name)
    return None


def _dotted(node: ast.AST) -> str | None:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = _dotted(node.value)
        return None if base is None else f"{base}.{node.attr}"
    return None


def _value(node: ast.AST) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        inner = _value(node.operand)
        if isinstance(inner, int | float) and not isinstance(inner, bool):
            return -inner
    if isinstance(node, ast.List | ast.Tuple):
        items = [_value(e) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict) and None not in node.keys:
        return {_value(k): _value(v) for k, v in zip(node.keys, node.values, strict=True)}
    if (
        isinstance(node, ast.Call)
        and _dotted(node.func) == "dict"
        and not node.args
        and all(kw.arg for kw in node.keywords)
    ):
        return {kw.arg: _value(kw.value) for kw in node.keywords}
    dotted = _dotted(node)
    if dotted is not None and (cls := _allowed(dotted)) is not None:
        return cls
    names = ", ".join(f"th.{m}.{n}" for m, ns in ALLOWED.items() for n in ns)
    raise UsageError(
        f"policy_kwargs: {ast.unparse(node)!r} is not allowed; use literals, dict(...) and "
        f"the classes {names}"
    )


def parse_policy_kwargs(text: str) -> dict[str, Any]:
    """The dict a ``policy_kwargs`` string describes (see the module docstring).

    :param text: e.g. ``"dict(optimizer_class=th.optim.Adam, net_arch=[64])"``.
    :raises UsageError: on a syntax error, a non-dict value or anything not allowed.
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as e:
        raise UsageError(f"policy_kwargs {text!r} is not valid Python syntax: {e.msg}") from None
    value = _value(tree.body)
    if not isinstance(value, dict):
        raise UsageError(f"policy_kwargs {text!r} must be a dict, got {type(value).__name__}")
    return value
