//! `emtrack-recorder` on its own: `--help`, and a broken config refused with a message naming
//! the file and the key. (This test is also what makes cargo build the binary for the pipeline
//! harness in `tests/`.)

#[test]
fn help_and_broken_configs_get_clear_answers() {
    emtrack_tests::check_service_command_line(env!("CARGO_BIN_EXE_emtrack-recorder"));
}
