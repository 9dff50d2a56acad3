"""liga_ref.testing: check an implementation of an op against the oracle from pytest.

(Being built in this branch: `check` and `assert_conforms` hand the candidate to the
Rust conformance driver, so that generation, judging and shrinking are the code a Rust
candidate meets.)
"""
