//! The joint-order contract: doggy-rt's order (FL, FR, RL, RR) ↔ the SDK's motor order
//! (FR 0–2, FL 3–5, RR 6–8, RL 9–11), mapped by name.

use doggy_contract::{JOINT_NAMES, NUM_JOINTS};

/// Joint name of each SDK motor index 0–11.
pub const SDK_MOTOR_NAMES: [&str; NUM_JOINTS] = [
    "FR_hip", "FR_thigh", "FR_calf", "FL_hip", "FL_thigh", "FL_calf", "RR_hip", "RR_thigh",
    "RR_calf", "RL_hip", "RL_thigh", "RL_calf",
];

/// Foot order of `foot_force` in `LowState_` (the SDK's leg order).
pub const SDK_FOOT_NAMES: [&str; 4] = ["FR", "FL", "RR", "RL"];

/// `map[i]` = SDK motor index of contract joint `i`, derived from the names.
pub fn contract_to_sdk() -> [usize; NUM_JOINTS] {
    let mut map = [0; NUM_JOINTS];
    for (i, name) in JOINT_NAMES.iter().enumerate() {
        map[i] = SDK_MOTOR_NAMES
            .iter()
            .position(|n| n == name)
            .expect("every contract joint is an SDK motor");
    }
    map
}

/// `map[k]` = contract joint index of SDK motor `k`.
pub fn sdk_to_contract() -> [usize; NUM_JOINTS] {
    let mut map = [0; NUM_JOINTS];
    for (i, k) in contract_to_sdk().into_iter().enumerate() {
        map[k] = i;
    }
    map
}

/// `map[f]` = SDK foot index of contract foot `f`.
pub fn contract_feet_to_sdk() -> [usize; 4] {
    let mut map = [0; 4];
    for (f, name) in doggy_contract::FOOT_NAMES.iter().enumerate() {
        map[f] = SDK_FOOT_NAMES
            .iter()
            .position(|n| n == name)
            .expect("every contract foot is an SDK foot");
    }
    map
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_map_is_the_documented_permutation_and_its_own_inverse() {
        let m = contract_to_sdk();
        assert_eq!(m, [3, 4, 5, 0, 1, 2, 9, 10, 11, 6, 7, 8]);
        assert_eq!(sdk_to_contract(), m);
        for i in 0..NUM_JOINTS {
            assert_eq!(m[m[i]], i);
            assert_eq!(SDK_MOTOR_NAMES[m[i]], JOINT_NAMES[i]);
        }
        assert_eq!(contract_feet_to_sdk(), [1, 0, 3, 2]);
    }
}
