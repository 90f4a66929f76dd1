"""The report's studies: a study's module defines its report.study.Study objects, which report.study.registry finds;
a study in parts keeps them in modules beside it that define none (beyond_numbers.py, beyond_cells.py, ...)."""
