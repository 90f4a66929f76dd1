# @package _global_
# This project's protocol (the paper's text, docs/design.md), the default; protocol=authors: the released notebooks'.
protocol: ours
