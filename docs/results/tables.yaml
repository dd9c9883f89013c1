# The committed policy tables: each is the `block` of its `page`, generated from its `suite`'s
# CSV, and a row of the summary page's `summary` block (paths relative to this file):
#   python -m tagrl.results.headline --tables docs/results/tables.yaml [--check]
# Which runs made each table, and the looks taken before it, are said on its page.
summary: ../../README.md
tables:
  search:
    config: configs/search.yaml
    suite_name: held-out-2048
    suite: search/pool2-3072k-2048/ablations.csv
    beat: [sweep, greedy]
    page: ../results.md
    anchor: a-policy-for-unseen-scenarios-issue-16
    block: search
  drift:
    config: configs/drift.yaml
    suite_name: drift-held-out-2048
    suite: drift/held-out-2048/ablations.csv
    beat: [greedy, expanding_square, sector, parallel_track, creeping_line]
    page: ../results.md
    anchor: a-policy-for-drifting-targets-issue-35
    block: drift
