//! How instructions name the scene's objects, for the data set's reworded
//! samples.
//!
//! Each object has a colour, one or more nouns and, for some, a category
//! ("vegetable", "utensil"). A phrase names an object by noun, colour and
//! noun, category, or colour and category; it may be used only where it is
//! unique in the scene: no other object there answers to it (with a carrot
//! and an eggplant on the table, "the vegetable" names neither, "the orange
//! vegetable" names the carrot). Every object's SimplerEnv description ("the
//! spoon", "the green block", "the yellow basket") is one of its phrases, so
//! the canonical instructions stay inside the training distribution.
//! Position words ("the left one") are not generated yet.

use rand::Rng;

use crate::objects::ObjectKind;

/// What a phrase can say of an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attributes {
    pub colour: &'static str,
    /// Nouns that name it ("cube", "block").
    pub nouns: &'static [&'static str],
    /// The class it belongs to, when a phrase may name it that way.
    pub category: Option<&'static str>,
}

/// The attributes of a kind of object (distractors included: they decide
/// which phrases are unique).
pub fn attributes(kind: ObjectKind) -> Attributes {
    let a = |colour, nouns, category| Attributes {
        colour,
        nouns,
        category,
    };
    match kind {
        ObjectKind::Spoon => a("silver", &["spoon"], Some("utensil")),
        ObjectKind::Carrot => a("orange", &["carrot"], Some("vegetable")),
        ObjectKind::Eggplant => a("purple", &["eggplant", "aubergine"], Some("vegetable")),
        ObjectKind::GreenCube => a("green", &["block", "cube"], None),
        ObjectKind::YellowCube => a("yellow", &["block", "cube"], None),
        ObjectKind::Towel => a("blue", &["towel", "cloth"], None),
        ObjectKind::Plate => a("white", &["plate", "dish"], None),
        ObjectKind::YellowBasket => a("yellow", &["basket"], Some("container")),
        // The order of `objects::DISTRACTORS`.
        ObjectKind::Distractor(i) => match i % crate::objects::DISTRACTORS.len() {
            0 => a("red", &["ball"], Some("toy")),
            1 => a("blue", &["cup"], Some("container")),
            2 => a("orange", &["box"], Some("container")),
            3 => a("white", &["bottle"], Some("container")),
            4 => a("pink", &["sponge"], None),
            _ => a("brown", &["potato"], Some("vegetable")),
        },
    }
}

/// One way of naming an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phrase {
    Noun(&'static str),
    ColourNoun(&'static str),
    Category,
    ColourCategory,
}

impl Phrase {
    /// Whether an object with attributes `a` answers to this phrase of `of`.
    fn fits(self, of: &Attributes, a: &Attributes) -> bool {
        match self {
            Phrase::Noun(n) => a.nouns.contains(&n),
            Phrase::ColourNoun(n) => a.colour == of.colour && a.nouns.contains(&n),
            Phrase::Category => of.category.is_some() && a.category == of.category,
            Phrase::ColourCategory => {
                of.category.is_some() && a.category == of.category && a.colour == of.colour
            }
        }
    }

    fn text(self, of: &Attributes) -> String {
        let category = of.category.unwrap_or_default();
        match self {
            Phrase::Noun(n) => format!("the {n}"),
            Phrase::ColourNoun(n) => format!("the {} {n}", of.colour),
            Phrase::Category => format!("the {category}"),
            Phrase::ColourCategory => format!("the {} {category}", of.colour),
        }
    }
}

/// Every phrase that names `scene[index]` and no other object of `scene`,
/// in a fixed order.
pub fn unique_phrases(scene: &[ObjectKind], index: usize) -> Vec<String> {
    let of = attributes(scene[index]);
    let mut phrases: Vec<Phrase> = Vec::new();
    for &n in of.nouns {
        phrases.push(Phrase::Noun(n));
        phrases.push(Phrase::ColourNoun(n));
    }
    if of.category.is_some() {
        phrases.push(Phrase::Category);
        phrases.push(Phrase::ColourCategory);
    }
    phrases
        .into_iter()
        .filter(|p| {
            scene
                .iter()
                .enumerate()
                .all(|(j, k)| j == index || !p.fits(&of, &attributes(*k)))
        })
        .map(|p| p.text(&of))
        .collect()
}

/// An instruction to put the object named `source` on the receptacle `goal`
/// named `goal_phrase` (phrases with their article), in the verb SimplerEnv's
/// instruction for that receptacle uses: "stack ... on" the yellow cube,
/// "put ... into" the basket, "put ... on" the rest.
pub fn instruction(goal: ObjectKind, source: &str, goal_phrase: &str) -> String {
    match goal {
        ObjectKind::YellowCube => format!("stack {source} on {goal_phrase}"),
        ObjectKind::YellowBasket => format!("put {source} into {goal_phrase}"),
        _ => format!("put {source} on {goal_phrase}"),
    }
}

/// The words of one sample: the instruction and the source and goal phrases.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Wording {
    pub instruction: String,
    pub source: String,
    pub goal: String,
}

/// A reworded instruction for `scene` (its source first, its goal second):
/// source and goal each named by a phrase drawn from their unique ones.
/// `None` when an object has no unique phrase (two identical objects).
pub fn reworded(scene: &[ObjectKind], rng: &mut impl Rng) -> Option<Wording> {
    let mut pick = |index: usize| {
        let phrases = unique_phrases(scene, index);
        (!phrases.is_empty()).then(|| phrases[rng.random_range(0..phrases.len())].clone())
    };
    let source = pick(0)?;
    let goal = pick(1)?;
    Some(Wording {
        instruction: instruction(scene[1], &source, &goal),
        source,
        goal,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::objects::{DISTRACTORS, ObjectModel};
    use crate::tasks::Task;

    #[test]
    fn phrases_are_unique_in_the_scene() {
        use ObjectKind::*;
        // Carrot and eggplant and a potato: no "the vegetable"; colour decides.
        let scene = [Carrot, Plate, Eggplant, Distractor(5)];
        assert_eq!(
            unique_phrases(&scene, 0),
            ["the carrot", "the orange carrot", "the orange vegetable"]
        );
        // Two blocks: only their colours tell them apart.
        let scene = [GreenCube, YellowCube];
        assert_eq!(
            unique_phrases(&scene, 1),
            ["the yellow block", "the yellow cube"]
        );
        // Alone, the spoon is also "the utensil".
        assert!(unique_phrases(&[Spoon, Towel], 0).contains(&"the utensil".to_string()));
        // Two identical objects have no unique phrase.
        assert!(unique_phrases(&[Carrot, Plate, Carrot], 0).is_empty());
    }

    #[test]
    fn every_canonical_description_is_a_phrase_and_distractors_match_their_models() {
        for task in Task::ALL {
            let scene = [task.source(), task.goal()];
            for (index, kind) in scene.iter().enumerate() {
                let description = ObjectModel::of(*kind).description;
                assert!(
                    unique_phrases(&scene, index).contains(&description),
                    "{description} of {task:?}"
                );
            }
        }
        for (i, (description, _, _)) in DISTRACTORS.iter().enumerate() {
            let a = attributes(ObjectKind::Distractor(i));
            assert_eq!(
                *description,
                format!("the {} {}", a.colour, a.nouns[0]),
                "distractor {i}'s attributes follow objects::DISTRACTORS"
            );
        }
    }
}
