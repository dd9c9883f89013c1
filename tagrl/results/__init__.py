"""The results tools: suite statistics and tables (`suite`, `stats`), the one verdict rule
(`verdicts`), generated blocks in pages (`blocks`) and the pages' policy tables (`headline`,
`compare`, `pages`). The paper's experiments are `tagrl.reproduce`'s."""
