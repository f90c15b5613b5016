"""The paper's evaluation (section 2.3): ``metrics`` (numbers), ``figures`` (a dataset's figures),
``report_markdown`` (their tables) and ``report`` (the files, and the whole run on a detector)."""
