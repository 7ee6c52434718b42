//! The controller's error (C…) and warning (W…) codes, as the report byte 89 / 90 and register 15
//! carry them. Titles are the official SDK's (`xarm/core/config/x_code.py`).

use std::fmt;

macro_rules! codes {
    ($(#[$doc:meta])* $name:ident, $prefix:literal, { $($code:literal => $konst:ident: $title:literal,)* }) => {
        $(#[$doc])*
        #[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
        pub struct $name(pub u8);

        impl $name {
            $(
                #[doc = $title]
                pub const $konst: $name = $name($code);
            )*

            /// The official title of the code, or `None` for a code the SDK does not list.
            pub fn title(self) -> Option<&'static str> {
                match self.0 {
                    $($code => Some($title),)*
                    _ => None,
                }
            }

            /// Zero means "no error" / "no warning".
            pub fn is_set(self) -> bool {
                self.0 != 0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                match self.title() {
                    Some(title) => write!(f, "{}{} ({})", $prefix, self.0, title),
                    None => write!(f, "{}{} (unlisted code)", $prefix, self.0),
                }
            }
        }

        impl fmt::Debug for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "{}{}", $prefix, self.0)
            }
        }
    };
}

codes! {
    /// A controller error code (report byte 89, register 15 first byte). Any error puts the
    /// controller into state 4 and mode 0.
    ControllerError, "C", {
        1 => C1: "The Emergency Stop Button on the xArm Controller is pushed in to stop",
        2 => C2: "The Emergency IO of the Control Box is triggered",
        3 => C3: "The Emergency Stop Button of the Three-state Switch is pressed",
        10 => C10: "Servo motor error",
        11 => C11: "Servo motor 1 error",
        12 => C12: "Servo motor 2 error",
        13 => C13: "Servo motor 3 error",
        14 => C14: "Servo motor 4 error",
        15 => C15: "Servo motor 5 error",
        16 => C16: "Servo motor 6 error",
        17 => C17: "Servo motor 7 error",
        18 => C18: "Force Torque Sensor Communication Error",
        19 => C19: "End Effector Communication Error",
        21 => C21: "Kinematic Error",
        22 => C22: "Self-Collision Error",
        23 => C23: "Joints Angle Exceed Limit",
        24 => C24: "Speed Exceeds Limit",
        25 => C25: "Planning Error",
        26 => C26: "Linux RT Error",
        27 => C27: "Command Reply Error",
        28 => C28: "End Module Communication Error",
        30 => C30: "Feedback Speed Exceeds limit",
        31 => C31: "Collision Caused Abnormal Current",
        32 => C32: "Three-point drawing circle calculation error",
        33 => C33: "Controller GPIO Error",
        34 => C34: "Recording Timeout",
        35 => C35: "Safety Boundary Limit",
        36 => C36: "The number of delay commands exceeds the limit",
        37 => C37: "Abnormal movement in Manual Mode",
        38 => C38: "Abnormal Joint Angle",
        39 => C39: "Abnormal Communication Between Master and Slave IC of Power Board",
        40 => C40: "Solution failure of error-free joint trajectory",
        41 => C41: "The content of the friction file is invalid.",
        42 => C42: "The content of the calibration file is invalid.",
        50 => C50: "Six-axis Force Torque Sensor read error",
        51 => C51: "Six-axis Force Torque Sensor set mode error",
        52 => C52: "Six-axis Force Torque Sensor set zero error",
        53 => C53: "Six-axis Force Torque Sensor is overloaded or the reading exceeds the limit",
        60 => C60: "Linear speed exceeded limit in servo_j mode.",
        110 => C110: "Robot Arm Base Board Communication Error",
        111 => C111: "Control Box External 485 Device Communication Error",
    }
}

codes! {
    /// A controller warning code (report byte 90, register 15 second byte).
    ControllerWarning, "W", {
        11 => W11: "Current controller cache is full",
        12 => W12: "User instruction parameter error",
        13 => W13: "User command control code does not exist",
        14 => W14: "User instructions and parameters have no solution",
        15 => W15: "Modbus cmd full",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_print_with_their_titles() {
        assert_eq!(
            ControllerError::C23.to_string(),
            "C23 (Joints Angle Exceed Limit)"
        );
        assert_eq!(
            ControllerError(60).to_string(),
            "C60 (Linear speed exceeded limit in servo_j mode.)"
        );
        assert_eq!(ControllerError(99).to_string(), "C99 (unlisted code)");
        assert_eq!(
            ControllerWarning::W11.title(),
            Some("Current controller cache is full")
        );
        assert!(!ControllerError(0).is_set());
    }
}
