//! States of the SMA robot as digit strings (limb 1 leftmost), through the planner's model.

/// Parses a state of the SMA robot with `limbs` limbs written as a digit string (limb 1
/// leftmost) into its index 0..2^m: the planner's [`planner::Model::parse_state`].
pub fn parse_state(s: &str, limbs: usize) -> Result<u32, planner::ModelError> {
    let model = planner::Model::sma(limbs)?;
    Ok(model.parse_state(s)?.index() as u32)
}

/// Writes state index `s` of the SMA robot with `limbs` limbs as a digit string: the planner's
/// [`planner::Model::format_state`] (an index or width the robot cannot have is written as
/// `state S`, never a panic).
pub fn state_string(s: u32, limbs: usize) -> String {
    planner::Model::sma(limbs)
        .and_then(|m| Ok(m.format_state(m.state(s as usize)?)))
        .unwrap_or_else(|_| format!("state {s}"))
}
