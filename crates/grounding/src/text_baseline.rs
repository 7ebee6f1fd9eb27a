//! The text-coordinate baseline in Embodied-R1's conventions (REFERENCE.md §1).
//!
//! Prompts use Embodied-R1's ability templates with the shared reasoning
//! suffix; answers are `<answer><point>[[x, y], ...]</point></answer>` in
//! absolute pixels of the input image; parsing follows their evaluation code:
//! the answer is the first `<answer>(.*?)</answer>` (none: empty prediction),
//! the points are `<point>\[(.*?)\]</point>` wrapped in `[...]` and parsed as
//! JSON, and when that fails the fallback `\[(\d+\.?\d*),\s*(\d+\.?\d*)\]`
//! collects every pair. A parse failure is reported as such, never as a point.

use std::sync::LazyLock;

use pvla_contracts::TextOutput;
use regex::Regex;

/// Embodied-R1's shared reasoning-format suffix S.
pub const SUFFIX: &str = "You FIRST think about the reasoning process as an internal monologue and then provide the final answer. The reasoning process and answer are enclosed within <think> </think> and <answer> </answer> tags. The answer consists only of several coordinate points, with the overall format being: <think> reasoning process here </think><answer><point>[[x1, y1], [x2, y2], ...]</point></answer>";

/// The Embodied-R1 abilities whose templates the baseline uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ability {
    /// Referring expression grounding.
    Reg,
    /// Object-functional grounding.
    Ofg,
    /// Region reference grounding (the placement target).
    Rrg,
    /// Visual trace generation (8 points).
    Vtg,
}

const RRG_OPENING: &str = "You are currently a robot performing robotic manipulation tasks. The task instruction is: {instruction}. ";

/// The full prompt for `ability` and `instruction`.
pub fn prompt(ability: Ability, instruction: &str) -> String {
    let body = match ability {
        Ability::Reg => format!(
            "Provide one or more points coordinate of objects region {instruction}. The results are presented in a format <point>[[x1,y1], [x2,y2], ...]</point>. "
        ),
        Ability::Ofg => format!(
            "Please provide the 2D points coordinate of the region this sentence describes: {instruction}. The results are presented in a format <point>[[x1,y1], [x2,y2], ...]</point>. "
        ),
        Ability::Rrg => format!(
            "{}Use 2D points to mark the target location where the object you need to manipulate in the task should ultimately be moved. ",
            RRG_OPENING.replace("{instruction}", instruction)
        ),
        Ability::Vtg => format!(
            "{}Use 2D points to mark the manipulated object-centric waypoints to guide the robot to successfully complete the task. You must provide the points in the order of the trajectory, and the number of points must be 8. ",
            RRG_OPENING.replace("{instruction}", instruction)
        ),
    };
    format!("{body}{SUFFIX}")
}

/// The prompt a text head gives for a slot query (the text a slot's template
/// rendered): a point is asked with the OFG ability's region template, which
/// takes free text ("...this sentence describes: {query}"), so one rule serves
/// the pick and the place query alike; a trajectory with the VTG template.
pub fn slot_prompt(query: &str, output: TextOutput) -> String {
    match output {
        TextOutput::Point => prompt(Ability::Ofg, query),
        TextOutput::Trajectory { .. } => prompt(Ability::Vtg, query),
    }
}

/// An answer in Embodied-R1's format, pixels rounded to integers.
pub fn format_answer(points_px: &[[f64; 2]]) -> String {
    let inner: Vec<String> = points_px
        .iter()
        .map(|p| format!("[{}, {}]", p[0].round() as i64, p[1].round() as i64))
        .collect();
    format!("<answer><point>[{}]</point></answer>", inner.join(", "))
}

/// Why an output gave no points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParseFailure {
    /// No `<answer>...</answer>` span.
    NoAnswer,
    /// An answer, but neither the JSON list nor the fallback regex yielded a point.
    NoPoints,
}

/// The points an output yields, or why it yields none.
#[derive(Debug, Clone, PartialEq)]
pub enum Parsed {
    /// Points in absolute pixels, in output order; `fallback` when the JSON parse failed.
    Points {
        points: Vec<[f64; 2]>,
        fallback: bool,
    },
    /// A parse failure, counted apart from wrong points.
    Failed(ParseFailure),
}

static ANSWER: LazyLock<Regex> =
    LazyLock::new(|| Regex::new(r"<answer>(.*?)</answer>").expect("valid regex"));
static POINT: LazyLock<Regex> =
    LazyLock::new(|| Regex::new(r"<point>\[(.*?)\]</point>").expect("valid regex"));
static FALLBACK: LazyLock<Regex> =
    LazyLock::new(|| Regex::new(r"\[(\d+\.?\d*),\s*(\d+\.?\d*)\]").expect("valid regex"));

/// Parses a model output the way Embodied-R1's evaluation does.
pub fn parse(output: &str) -> Parsed {
    let Some(answer) = ANSWER
        .captures(output)
        .and_then(|c| c.get(1))
        .map(|m| m.as_str())
    else {
        return Parsed::Failed(ParseFailure::NoAnswer);
    };
    if let Some(inner) = POINT.captures(answer).and_then(|c| c.get(1))
        && let Ok(list) = serde_json::from_str::<Vec<Vec<f64>>>(&format!("[{}]", inner.as_str()))
        && !list.is_empty()
        && list
            .iter()
            .all(|p| p.len() == 2 && p.iter().all(|v| v.is_finite()))
    {
        return Parsed::Points {
            points: list.into_iter().map(|p| [p[0], p[1]]).collect(),
            fallback: false,
        };
    }
    let points: Vec<[f64; 2]> = FALLBACK
        .captures_iter(answer)
        .filter_map(|c| Some([c[1].parse().ok()?, c[2].parse().ok()?]))
        .collect();
    if points.is_empty() {
        Parsed::Failed(ParseFailure::NoPoints)
    } else {
        Parsed::Points {
            points,
            fallback: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn points(p: Parsed) -> Vec<[f64; 2]> {
        match p {
            Parsed::Points { points, .. } => points,
            Parsed::Failed(f) => panic!("unexpected failure {f:?}"),
        }
    }

    #[test]
    fn well_formed_outputs_parse_as_json() {
        let out = "<think>the plate is right</think><answer><point>[[412, 233], [420, 240]]</point></answer>";
        assert_eq!(
            parse(out),
            Parsed::Points {
                points: vec![[412.0, 233.0], [420.0, 240.0]],
                fallback: false
            }
        );
        assert_eq!(
            points(parse(&format_answer(&[[12.4, 7.6]]))),
            vec![[12.0, 8.0]]
        );
        assert_eq!(
            points(parse("<answer><point>[[1.5, 2.25]]</point></answer>")),
            vec![[1.5, 2.25]]
        );
    }

    #[test]
    fn malformed_json_uses_the_fallback_regex() {
        // Trailing comma: not JSON; the fallback finds the pair.
        let p = parse("<answer><point>[[10, 20],]</point></answer>");
        assert_eq!(
            p,
            Parsed::Points {
                points: vec![[10.0, 20.0]],
                fallback: true
            }
        );
        // Missing </point>: the point regex fails, the fallback still finds both pairs.
        assert_eq!(
            points(parse("<answer>[[1, 2], [3,4]]</answer>")),
            vec![[1.0, 2.0], [3.0, 4.0]]
        );
        // A triple is not a point list; the fallback regex does not match "[1, 2, 3]" either.
        assert_eq!(
            parse("<answer><point>[[1, 2, 3]]</point></answer>"),
            Parsed::Failed(ParseFailure::NoPoints)
        );
    }

    #[test]
    fn empty_and_missing_answers_are_failures() {
        assert_eq!(parse(""), Parsed::Failed(ParseFailure::NoAnswer));
        assert_eq!(
            parse("<point>[[1, 2]]</point>"),
            Parsed::Failed(ParseFailure::NoAnswer)
        );
        assert_eq!(
            parse("<answer></answer>"),
            Parsed::Failed(ParseFailure::NoPoints)
        );
        assert_eq!(
            parse("<answer><point>[]</point></answer>"),
            Parsed::Failed(ParseFailure::NoPoints)
        );
    }

    #[test]
    fn adversarial_outputs() {
        // Only the first answer counts.
        assert_eq!(
            points(parse(
                "<answer><point>[[5, 6]]</point></answer><answer><point>[[7, 8]]</point></answer>"
            )),
            vec![[5.0, 6.0]]
        );
        // `.` does not cross a newline, as in Python's re without DOTALL.
        assert_eq!(
            parse("<answer><point>[[5,\n 6]]</point></answer>"),
            Parsed::Failed(ParseFailure::NoAnswer)
        );
        // Negative coordinates are JSON but the fallback regex would not take them; JSON wins.
        assert_eq!(
            points(parse("<answer><point>[[-5, 6]]</point></answer>")),
            vec![[-5.0, 6.0]]
        );
        // Injected text around numbers: the fallback takes only well-formed pairs.
        assert_eq!(
            points(parse("<answer>[x, 3] then [12.5, 4] and [7,]</answer>")),
            vec![[12.5, 4.0]]
        );
        // A huge number parses but stays a number; non-finite JSON is impossible, so is NaN.
        assert_eq!(
            parse("<answer><point>[[NaN, 1]]</point></answer>"),
            Parsed::Failed(ParseFailure::NoPoints)
        );
    }

    #[test]
    fn prompts_follow_the_templates() {
        let p = prompt(Ability::Rrg, "put carrot on plate");
        assert!(p.starts_with("You are currently a robot performing robotic manipulation tasks. The task instruction is: put carrot on plate. Use 2D points"));
        assert!(p.ends_with("[[x1, y1], [x2, y2], ...]</point></answer>"));
        assert!(prompt(Ability::Vtg, "x").contains("the number of points must be 8. You FIRST"));
        assert!(prompt(Ability::Ofg, "the spoon handle").starts_with("Please provide the 2D points coordinate of the region this sentence describes: the spoon handle."));
    }
}
