//! The wire contract and the model must agree on every dimension: both crates are
//! leaves and define their own constants, so this test is what ties them together.

#[test]
fn joint_count_matches_model() {
    assert_eq!(rtarm_protocol::N_JOINTS, rtarm_model::N);
}

#[test]
fn task_dimension_matches_model() {
    assert_eq!(rtarm_protocol::N_TASK, rtarm_model::M);
}

#[test]
fn parameter_count_matches_model() {
    assert_eq!(rtarm_protocol::N_PARAMS, rtarm_model::P);
}
