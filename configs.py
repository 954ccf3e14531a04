"""Dataclass configs on the command line: one --flag per field, its docstring as the help.

    python train.py --help                     # TrainConfig's fields, with their docstrings

The docstring under each field (the CleanRL and nanoGPT way of documenting a setting) is read from
the source, so the help and the code cannot drift apart.
"""
from dataclasses import fields
import argparse
import ast
import inspect


def field_docs(cls) -> dict:
    """The docstring under each field of a dataclass (they become --help)."""
    tree = ast.parse(inspect.getsource(cls).lstrip())
    body, docs = tree.body[0].body, {}
    for node, following in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(following, ast.Expr) \
                and isinstance(following.value, ast.Constant):
            docs[node.target.id] = " ".join(following.value.value.split())
    return docs


def add_config_flags(parser, cls):
    """One --flag per dataclass field, with its docstring and default as help."""
    docs = field_docs(cls)
    for f in fields(cls):
        flag = "--" + f.name.replace("_", "-")
        text = f"{docs.get(f.name, '')} (default: {f.default})"
        if f.type in (bool, "bool"):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction,
                                default=argparse.SUPPRESS, help=text)
        else:
            parser.add_argument(flag, type=type(f.default), default=argparse.SUPPRESS, help=text)
