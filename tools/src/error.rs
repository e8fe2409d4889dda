//! The one exit-code convention of every `jumble` command.
//!
//! | code | meaning |
//! |------|---------|
//! | 0    | done |
//! | 1    | a runtime failure (a process, the shared memory, the disk) |
//! | 2    | bad input: a file, a flag or a config value, named in the message |
//! | 130  | interrupted (Ctrl-C); what was finished is kept |
//!
//! clap's own usage errors (an unknown flag, a missing value) exit 2 as well. A command returns
//! [`CliResult`]; `?` on any other error makes it a runtime failure, and [`BadInput::bad_input`]
//! (or [`CliError::bad_input`]) marks the errors that are the user's input.

use std::fmt;
use std::process::ExitCode;

/// Why a command did not finish, as its exit code tells a script.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Exit {
    /// Exit code 1.
    Failure,
    /// Exit code 2.
    BadInput,
    /// Exit code 130 (128 + SIGINT, what a shell reports for Ctrl-C).
    Interrupted,
}

impl Exit {
    pub fn code(self) -> u8 {
        match self {
            Exit::Failure => 1,
            Exit::BadInput => 2,
            Exit::Interrupted => 130,
        }
    }
}

/// A command's failure: the error (with its context chain) and the exit code it maps to.
#[derive(Debug)]
pub struct CliError {
    pub exit: Exit,
    pub error: anyhow::Error,
}

/// What every command returns; `Ok` exits 0.
pub type CliResult = Result<(), CliError>;

impl CliError {
    /// The user's input cannot be used; the message must name the file, flag or config key.
    pub fn bad_input(error: impl Into<anyhow::Error>) -> Self {
        CliError {
            exit: Exit::BadInput,
            error: error.into(),
        }
    }

    /// Stopped by Ctrl-C; the message says what was kept.
    pub fn interrupted(message: impl fmt::Display) -> Self {
        CliError {
            exit: Exit::Interrupted,
            error: anyhow::anyhow!("interrupted: {message}"),
        }
    }

    /// Prints the error on stderr and gives the process's exit code.
    pub fn report(&self) -> ExitCode {
        match self.exit {
            Exit::Interrupted => eprintln!("jumble: {:#}", self.error),
            Exit::Failure | Exit::BadInput => eprintln!("jumble: error: {:#}", self.error),
        }
        ExitCode::from(self.exit.code())
    }
}

/// Any error met with `?` is a runtime failure unless marked otherwise.
impl<E: Into<anyhow::Error>> From<E> for CliError {
    fn from(error: E) -> Self {
        CliError {
            exit: Exit::Failure,
            error: error.into(),
        }
    }
}

/// Marks a result's error as bad input.
pub trait BadInput<T> {
    fn bad_input(self) -> Result<T, CliError>;
}

impl<T, E: Into<anyhow::Error>> BadInput<T> for Result<T, E> {
    fn bad_input(self) -> Result<T, CliError> {
        self.map_err(CliError::bad_input)
    }
}

/// Returns early with a bad-input error when the condition does not hold (like
/// `anyhow::ensure!`).
#[macro_export]
macro_rules! ensure_input {
    ($cond:expr, $($arg:tt)+) => {
        if !$cond {
            return Err($crate::CliError::bad_input(anyhow::anyhow!($($arg)+)));
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(path: &str) -> CliResult {
        std::fs::read_to_string(path)?;
        Ok(())
    }

    #[test]
    fn question_mark_is_a_runtime_failure_and_bad_input_is_marked() {
        let err = read("/nonexistent/jumble").expect_err("no such file");
        assert_eq!(err.exit, Exit::Failure);
        let err = std::fs::read_to_string("/nonexistent/jumble")
            .bad_input()
            .expect_err("no such file");
        assert_eq!(err.exit, Exit::BadInput);
        assert_eq!(Exit::BadInput.code(), 2);
        assert_eq!(CliError::interrupted("x").exit.code(), 130);
    }
}
