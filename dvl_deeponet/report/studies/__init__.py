"""The report's studies: each module defines its report.study.Study objects, which report.study.registry finds."""
