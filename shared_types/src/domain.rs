//! The domain vocabulary every crate shares: the two tasks of the paper's Sec. VI, where a
//! grasped object goes and where an object is, what became of a grasp, and the task's reward
//! rule. The simulator scores with [`reward`] and the planner's model predicts with it, so the
//! two can never disagree.
//!
//! Each of these crosses process boundaries as a code: [`wire_codes!`] declares the enum, its
//! codes and names once, and a code that is not one of them is an error naming the field.

use crate::error::WireError;

/// Declare a fieldless enum with explicit wire codes: `from_code` (an unknown code is a
/// [`WireError::Field`] naming `$field`), `code`, `name` (the serde name) and `ALL`.
macro_rules! wire_codes {
    (
        $(#[$meta:meta])*
        pub enum $name:ident: $repr:ident, field $field:literal {
            $( $(#[$vmeta:meta])* $variant:ident = $code:literal => $text:literal, )+
        }
    ) => {
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
        #[repr($repr)]
        $(#[$meta])*
        pub enum $name {
            $( $(#[$vmeta])* #[serde(rename = $text)] $variant = $code, )+
        }

        impl $name {
            pub const ALL: [$name; [$($text),+].len()] = [$($name::$variant),+];

            /// The value of a wire code; an unknown code is an error, never a default.
            pub fn from_code(code: $repr) -> Result<$name, WireError> {
                match code {
                    $( $code => Ok($name::$variant), )+
                    _ => Err(WireError::Field {
                        field: $field,
                        reason: concat!("unknown ", $field, " code"),
                    }),
                }
            }

            pub fn code(self) -> $repr {
                self as $repr
            }

            /// The name configuration files and logs use.
            pub fn name(self) -> &'static str {
                match self {
                    $( $name::$variant => $text, )+
                }
            }

            /// The value of a name as [`Self::name`] spells it.
            pub fn parse(name: &str) -> Option<$name> {
                Self::ALL.into_iter().find(|v| v.name() == name)
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}
pub(crate) use wire_codes;

wire_codes! {
    /// The two tasks of the paper's Sec. VI.
    pub enum Task: u32, field "task" {
        /// Move as many objects off the table as possible.
        Clearing = 0 => "clearing",
        /// Put fully red objects into the red box; other objects may be moved aside.
        Search = 1 => "search",
    }
}

wire_codes! {
    /// Where a grasped object is taken.
    pub enum Destination: u8, field "destination" {
        /// Off the table (table clearing; moving aside in search).
        Away = 0 => "away",
        RedBox = 1 => "red_box",
        GreenBox = 2 => "green_box",
    }
}

wire_codes! {
    /// Where an object of the simulated world is.
    pub enum Location: u8, field "location" {
        OnTable = 0 => "on_table",
        RedBox = 1 => "red_box",
        GreenBox = 2 => "green_box",
        /// Moved off the table to somewhere that is not a box (table clearing), or fell off it.
        Away = 3 => "away",
    }
}

impl Location {
    /// Where an object that left the table went; `None` while it is on the table.
    pub fn destination(self) -> Option<Destination> {
        match self {
            Location::OnTable => None,
            Location::RedBox => Some(Destination::RedBox),
            Location::GreenBox => Some(Destination::GreenBox),
            Location::Away => Some(Destination::Away),
        }
    }
}

impl From<Destination> for Location {
    fn from(destination: Destination) -> Location {
        match destination {
            Destination::RedBox => Location::RedBox,
            Destination::GreenBox => Location::GreenBox,
            Destination::Away => Location::Away,
        }
    }
}

wire_codes! {
    /// What became of a grasp command.
    pub enum GraspStatus: u8, field "status" {
        Success = 0 => "success",
        Failure = 1 => "failure",
        /// The command was refused before anything moved (unsafe or malformed).
        Rejected = 2 => "rejected",
        /// The arm reported an internal fault.
        Fault = 3 => "fault",
        /// No answer within the timeout (set by the client, never sent by the arm).
        Timeout = 4 => "timeout",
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
            assert_eq!(Destination::from_code(d.code()), Ok(d));
        }
        assert!(Destination::from_code(3).is_err());
        for s in [
            GraspStatus::Success,
            GraspStatus::Failure,
            GraspStatus::Rejected,
            GraspStatus::Fault,
            GraspStatus::Timeout,
        ] {
            assert_eq!(GraspStatus::from_code(s.code()), Ok(s));
        }
        assert!(GraspStatus::from_code(5).is_err());
        for l in Location::ALL {
            assert_eq!(Location::from_code(l.code()), Ok(l));
            assert_eq!(Location::parse(l.name()), Some(l));
        }
        assert!(Location::from_code(4).is_err());
    }

    #[test]
    fn serde_names_are_the_wire_names() {
        let json = serde_json::to_string(&[Destination::RedBox, Destination::Away]).unwrap();
        assert_eq!(json, r#"["red_box","away"]"#);
        let t: Task = serde_json::from_str(r#""search""#).unwrap();
        assert_eq!(t, Task::Search);
    }
}
