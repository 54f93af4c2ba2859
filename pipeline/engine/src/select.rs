//! Choosing instances by pattern, for targeted runs (`reproduce --only`): a stage name, an
//! identity with shell-style globs, or a key prefix. Patterns see identities as plain strings,
//! so this knows no more of the application than the graph does.

use crate::error::{EngineError, Result};
use crate::graph::{Graph, NodeId};

/// How many near misses a pattern that matches nothing is answered with.
const SUGGESTIONS: usize = 3;

/// The shortest key prefix taken as one: shorter hex strings are too likely to be meant as names.
/// The fewest hex digits a key prefix may have, wherever an instance can be named by one.
pub const MIN_KEY_PREFIX: usize = 6;

/// The instances any of `patterns` matches, each once, in the graph's (topological) order.
/// A pattern that matches nothing is an error naming it and its closest identities, so that a
/// typo never silently runs less than was asked for.
pub fn select(graph: &Graph, patterns: &[String]) -> Result<Vec<NodeId>> {
    let mut chosen = vec![false; graph.len()];
    for pattern in patterns {
        let matched = matching(graph, pattern);
        if matched.is_empty() {
            return Err(EngineError::NoMatch { pattern: pattern.clone(), closest: closest(graph, pattern) });
        }
        for id in matched {
            chosen[id.0] = true;
        }
    }
    Ok(graph.nodes().iter().filter(|n| chosen[n.id.0]).map(|n| n.id).collect())
}

/// The instances one pattern matches: all of a stage (`decoder`), those whose key starts with
/// it (at least [`MIN_KEY_PREFIX`] hex digits), and those whose identity it matches as a glob.
pub fn matching(graph: &Graph, pattern: &str) -> Vec<NodeId> {
    let prefix = is_key_prefix(pattern).then(|| pattern.to_ascii_lowercase());
    graph
        .nodes()
        .iter()
        .filter(|n| {
            n.parts.stage == pattern
                || prefix.as_ref().is_some_and(|p| n.key.to_hex().starts_with(p.as_str()))
                || glob_match(pattern, &n.identity)
        })
        .map(|n| n.id)
        .collect()
}

fn is_key_prefix(pattern: &str) -> bool {
    pattern.len() >= MIN_KEY_PREFIX && pattern.len() <= 64 && pattern.chars().all(|c| c.is_ascii_hexdigit())
}

/// Shell-style matching of a whole identity: `*` is any run of characters (`/` and brackets
/// included, so `rollout[*]` is every rollout), `?` is one character, everything else is
/// literal. Brackets are literal because identities hold them (`decoder[s02]`): a shell's
/// `[...]` class would make every identity pattern mean something else.
pub fn glob_match(pattern: &str, text: &str) -> bool {
    distance(pattern, text) == 0
}

/// How many characters of `text` must be inserted, deleted or replaced before `pattern`
/// matches it as a glob: 0 exactly when it matches. One measure both decides matches and
/// ranks near misses, so a suggestion is never something the pattern would have matched.
pub fn distance(pattern: &str, text: &str) -> usize {
    let p: Vec<char> = pattern.chars().collect();
    let t: Vec<char> = text.chars().collect();
    // row[j]: the cost of matching the pattern so far against t[..j].
    let mut row: Vec<usize> = (0..=t.len()).collect();
    for &pc in &p {
        let mut next = vec![0; t.len() + 1];
        next[0] = row[0] + usize::from(pc != '*');
        for j in 1..=t.len() {
            next[j] = if pc == '*' {
                // The star matches nothing more, or one more character.
                row[j].min(next[j - 1])
            } else {
                let substitute = row[j - 1] + usize::from(pc != '?' && pc != t[j - 1]);
                substitute.min(row[j] + 1).min(next[j - 1] + 1)
            };
        }
        row = next;
    }
    row[t.len()]
}

/// The identities (and stage names) fewest edits away from matching `pattern`.
pub(crate) fn closest(graph: &Graph, pattern: &str) -> Vec<String> {
    let mut candidates: Vec<String> = graph.nodes().iter().map(|n| n.identity.clone()).collect();
    for node in graph.nodes() {
        if !candidates.contains(&node.parts.stage) {
            candidates.push(node.parts.stage.clone());
        }
    }
    let mut ranked: Vec<(usize, String)> = candidates.into_iter().map(|c| (distance(pattern, &c), c)).collect();
    ranked.sort();
    ranked.into_iter().take(SUGGESTIONS).map(|(_, c)| c).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs_match_whole_identities_with_literal_brackets() {
        assert!(glob_match("rollout[a0.3/s02/*]", "rollout[a0.3/s02/seed1]"));
        assert!(glob_match("rollout[*]", "rollout[sparse/seed1]"));
        assert!(glob_match("decoder[s0?]", "decoder[s02]"));
        assert!(glob_match("decoder[s02]", "decoder[s02]"));
        assert!(glob_match("*", "report[smoke]"));
        // Whole identity, not a substring; `?` is exactly one character.
        assert!(!glob_match("decoder[s0]", "decoder[s02]"));
        assert!(!glob_match("decoder[s0?]", "decoder[s012]"));
        assert!(!glob_match("rollout[a0.3/*]", "metrics[a0.3/s02/seed1]"));
        // `[s0]` is not a class matching `s` or `0`.
        assert!(!glob_match("decoder[s0]2", "decoders2"));
        assert!(!glob_match("decoder[s02]", "decoder[s03]"));
    }

    #[test]
    fn distance_counts_the_edits_to_a_match() {
        assert_eq!(distance("decoder[s99]", "decoder[s02]"), 2);
        assert_eq!(distance("rollout[a0.5/*]", "rollout[a0.3/s02/seed1]"), 1);
        assert_eq!(distance("decodr", "decoder"), 1);
        assert_eq!(distance("", "ab"), 2);
        assert_eq!(distance("ab*", ""), 2);
    }
}
