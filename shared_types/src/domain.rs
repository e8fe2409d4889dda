//! The domain vocabulary every crate shares: the two tasks of the paper's Sec. VI, where a
//! grasped object goes, what became of a grasp, and the task's reward rule. The simulator scores
//! with [`reward`] and the planner's model predicts with it, so the two can never disagree.

use crate::error::WireError;

/// The two tasks of the paper's Sec. VI.
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// Move as many objects off the table as possible.
    Clearing = 0,
    /// Put fully red objects into the red box; other objects may be moved aside.
    Search = 1,
}

impl Task {
    pub const ALL: [Task; 2] = [Task::Clearing, Task::Search];

    /// The task's code on the wire.
    pub fn code(self) -> u32 {
        self as u32
    }

    /// The task of a wire code; an unknown code is an error, never a default.
    pub fn from_code(code: u32) -> Result<Task, WireError> {
        match code {
            0 => Ok(Task::Clearing),
            1 => Ok(Task::Search),
            _ => Err(WireError::Field {
                field: "task",
                reason: "unknown task code (0 clearing, 1 search)",
            }),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Task::Clearing => "clearing",
            Task::Search => "search",
        }
    }

    /// The task of a name as [`Task::name`] spells it.
    pub fn parse(name: &str) -> Option<Task> {
        Task::ALL.into_iter().find(|t| t.name() == name)
    }
}

impl std::fmt::Display for Task {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The reward of putting an object at `destination` in `task`; `fully_red` is whether every
/// part of the object is red.
///
/// Clearing: +1 per object moved off the table, wherever it goes. Search: +1 for a fully red
/// object in the red box, -1 for any other object (including a partly red one) there, 0 for the
/// green box and for `Away` (moving aside).
pub fn reward(task: Task, fully_red: bool, destination: Destination) -> i32 {
    match task {
        Task::Clearing => 1,
        Task::Search => match destination {
            Destination::RedBox if fully_red => 1,
            Destination::RedBox => -1,
            Destination::GreenBox | Destination::Away => 0,
        },
    }
}

/// Where a grasped object is taken.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Destination {
    /// Off the table (table clearing).
    Away = 0,
    RedBox = 1,
    GreenBox = 2,
}

impl Destination {
    pub fn from_u8(v: u8) -> Result<Self, WireError> {
        match v {
            0 => Ok(Destination::Away),
            1 => Ok(Destination::RedBox),
            2 => Ok(Destination::GreenBox),
            _ => Err(WireError::Field {
                field: "destination",
                reason: "unknown destination code",
            }),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Destination::Away => "away",
            Destination::RedBox => "red_box",
            Destination::GreenBox => "green_box",
        }
    }
}

/// What became of a grasp command.
#[repr(u8)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraspStatus {
    Success = 0,
    Failure = 1,
    /// The command was refused before anything moved (unsafe or malformed).
    Rejected = 2,
    /// The arm reported an internal fault.
    Fault = 3,
    /// No answer within the timeout (set by the client, never sent by the arm).
    Timeout = 4,
}

impl GraspStatus {
    pub fn from_u8(v: u8) -> Result<Self, WireError> {
        match v {
            0 => Ok(GraspStatus::Success),
            1 => Ok(GraspStatus::Failure),
            2 => Ok(GraspStatus::Rejected),
            3 => Ok(GraspStatus::Fault),
            4 => Ok(GraspStatus::Timeout),
            _ => Err(WireError::Field {
                field: "status",
                reason: "unknown grasp status",
            }),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            GraspStatus::Success => "success",
            GraspStatus::Failure => "failure",
            GraspStatus::Rejected => "rejected",
            GraspStatus::Fault => "fault",
            GraspStatus::Timeout => "timeout",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn task_codes_round_trip_and_unknown_codes_are_errors() {
        for t in Task::ALL {
            assert_eq!(Task::from_code(t.code()), Ok(t));
            assert_eq!(Task::parse(t.name()), Some(t));
        }
        assert!(Task::from_code(2).is_err());
        assert!(Task::from_code(u32::MAX).is_err());
        assert_eq!(Task::parse("sorting"), None);
    }

    #[test]
    fn rewards_per_task_and_destination() {
        for red in [false, true] {
            for d in [
                Destination::Away,
                Destination::RedBox,
                Destination::GreenBox,
            ] {
                assert_eq!(reward(Task::Clearing, red, d), 1);
            }
            assert_eq!(reward(Task::Search, red, Destination::GreenBox), 0);
            assert_eq!(reward(Task::Search, red, Destination::Away), 0);
        }
        assert_eq!(reward(Task::Search, true, Destination::RedBox), 1);
        assert_eq!(reward(Task::Search, false, Destination::RedBox), -1);
    }

    #[test]
    fn wire_codes_of_destinations_and_statuses_round_trip() {
        for d in [
            Destination::Away,
            Destination::RedBox,
            Destination::GreenBox,
        ] {
            assert_eq!(Destination::from_u8(d as u8), Ok(d));
        }
        assert!(Destination::from_u8(3).is_err());
        for s in [
            GraspStatus::Success,
            GraspStatus::Failure,
            GraspStatus::Rejected,
            GraspStatus::Fault,
            GraspStatus::Timeout,
        ] {
            assert_eq!(GraspStatus::from_u8(s as u8), Ok(s));
        }
        assert!(GraspStatus::from_u8(5).is_err());
    }
}
