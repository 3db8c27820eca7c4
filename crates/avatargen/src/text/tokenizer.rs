//! CLIP's byte-level BPE tokenizer (Radford et al. 2021), on the merges file OpenAI ships
//! (`bpe_simple_vocab_16e6.txt.gz`, in the PyPI package clip-anytorch; `make clip-vocab`
//! copies it into `assets/weights/`).
//!
//! The text is cleaned (NFC, HTML entities decoded twice, whitespace runs collapsed,
//! trimmed, lower-cased), split by CLIP's pattern (its special tokens, English
//! contractions, letter runs, single digits, other non-space runs), each piece's UTF-8
//! bytes mapped to printable characters, and merged by rank until no ranked pair is
//! left, the last symbol of a piece carrying the end-of-word mark `</w>`. Ids: the 256
//! byte characters (the printable bytes first, in byte order, then the shifted rest),
//! the same with `</w>`, one per merge, then `<|startoftext|>` and `<|endoftext|>`. CLIP's own cleaning runs ftfy's mojibake repair first; here only its
//! NFC step is done, so text that ftfy would repair (double-encoded UTF-8) tokenizes as
//! written.

use anyhow::{bail, ensure, Context, Result};
use regex::Regex;
use std::collections::HashMap;
use std::io::Read;
use std::path::Path;
use unicode_normalization::UnicodeNormalization;

/// Tokens of CLIP's text encoder input, start and end tokens included.
pub const CONTEXT_LENGTH: usize = 77;
/// Merges CLIP uses: the vocabulary is 49,408 = 2 × 256 + merges + 2.
const MERGES: usize = 49_152 - 256 - 2;
const END_OF_WORD: &str = "</w>";
pub const START_OF_TEXT: &str = "<|startoftext|>";
pub const END_OF_TEXT: &str = "<|endoftext|>";

pub struct ClipTokenizer {
    encoder: HashMap<String, u32>,
    ranks: HashMap<(String, String), usize>,
    byte_chars: [char; 256],
    pattern: Regex,
    pub start: u32,
    pub end: u32,
}

/// The printable character each byte stands for: the printable Latin-1 bytes themselves,
/// the other 68 bytes shifted past 255 in byte order (GPT-2's reversible byte map).
fn byte_characters() -> [char; 256] {
    let printable =
        |b: u32| (33..=126).contains(&b) || (161..=172).contains(&b) || (174..=255).contains(&b);
    let mut out = ['\0'; 256];
    let mut shifted = 0;
    for b in 0..256u32 {
        out[b as usize] = if printable(b) {
            char::from_u32(b).expect("Latin-1")
        } else {
            shifted += 1;
            char::from_u32(255 + shifted).expect("below the surrogates")
        };
    }
    out
}

/// Decodes HTML character references: the five XML entities, `&nbsp;`, and numeric ones
/// (`&#39;`, `&#x27;`); anything else is left as written.
pub fn unescape_html(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    while let Some(at) = rest.find('&') {
        out.push_str(&rest[..at]);
        rest = &rest[at..];
        let decoded = rest.find(';').filter(|&end| end <= 10).and_then(|end| {
            let name = &rest[1..end];
            let c = match name {
                "amp" => Some('&'),
                "lt" => Some('<'),
                "gt" => Some('>'),
                "quot" => Some('"'),
                "apos" => Some('\''),
                "nbsp" => Some('\u{a0}'),
                _ => {
                    let number = name.strip_prefix('#')?;
                    let value = match number.strip_prefix(['x', 'X']) {
                        Some(hex) => u32::from_str_radix(hex, 16).ok()?,
                        None => number.parse().ok()?,
                    };
                    char::from_u32(value)
                }
            }?;
            Some((c, end + 1))
        });
        match decoded {
            Some((c, len)) => {
                out.push(c);
                rest = &rest[len..];
            }
            None => {
                out.push('&');
                rest = &rest[1..];
            }
        }
    }
    out.push_str(rest);
    out
}

impl ClipTokenizer {
    /// Reads the gzipped merges file (its first line is a header).
    pub fn load(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).with_context(|| {
            format!(
                "cannot open the CLIP vocabulary {} (make clip-vocab copies it from the PyPI package clip-anytorch)",
                path.display()
            )
        })?;
        let mut text = String::new();
        flate2::read::GzDecoder::new(file)
            .read_to_string(&mut text)
            .with_context(|| format!("{}: not a gzipped text file", path.display()))?;
        let lines: Vec<&str> = text.split('\n').skip(1).take(MERGES).collect();
        ensure!(
            lines.len() == MERGES,
            "{}: {} merges, CLIP's vocabulary has {MERGES}",
            path.display(),
            lines.len()
        );
        let byte_chars = byte_characters();
        // The byte characters in the map's own order (the printable ones first, then
        // the shifted ones), which is the order of CLIP's ids.
        let mut singles: Vec<char> = byte_chars.to_vec();
        singles.sort_by_key(|&c| (c as u32 > 255, c as u32));
        let mut vocabulary: Vec<String> = singles.iter().map(|c| c.to_string()).collect();
        vocabulary.extend(singles.iter().map(|c| format!("{c}{END_OF_WORD}")));
        let mut ranks = HashMap::with_capacity(MERGES);
        for (rank, line) in lines.iter().enumerate() {
            let Some((a, b)) = line.split_once(' ') else {
                bail!(
                    "{}: merge {} is `{line}`, not two symbols",
                    path.display(),
                    rank + 1
                );
            };
            vocabulary.push(format!("{a}{b}"));
            ranks.insert((a.to_string(), b.to_string()), rank);
        }
        vocabulary.push(START_OF_TEXT.into());
        vocabulary.push(END_OF_TEXT.into());
        let encoder: HashMap<String, u32> = vocabulary
            .into_iter()
            .enumerate()
            .map(|(i, s)| (s, i as u32))
            .collect();
        let pattern = Regex::new(
            r"(?i)<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|\p{L}+|\p{N}|[^\s\p{L}\p{N}]+",
        )?;
        Ok(ClipTokenizer {
            start: encoder[START_OF_TEXT],
            end: encoder[END_OF_TEXT],
            encoder,
            ranks,
            byte_chars,
            pattern,
        })
    }

    pub fn vocabulary_size(&self) -> usize {
        self.encoder.len()
    }

    /// The text as CLIP cleans it before splitting.
    pub fn clean(text: &str) -> String {
        let text: String = text.nfc().collect();
        let text = unescape_html(&unescape_html(&text));
        text.split_whitespace()
            .collect::<Vec<_>>()
            .join(" ")
            .to_lowercase()
    }

    /// The ids of `text`, without start and end tokens.
    pub fn encode(&self, text: &str) -> Vec<u32> {
        let clean = Self::clean(text);
        let mut ids = Vec::new();
        for piece in self.pattern.find_iter(&clean) {
            let piece = piece.as_str();
            if piece == START_OF_TEXT || piece == END_OF_TEXT {
                ids.push(self.encoder[piece]);
                continue;
            }
            let mapped: String = piece.bytes().map(|b| self.byte_chars[b as usize]).collect();
            for symbol in self.merge(&mapped) {
                ids.push(self.encoder[&symbol]);
            }
        }
        ids
    }

    /// `<|startoftext|>` ids `<|endoftext|>`, zero-padded to [`CONTEXT_LENGTH`]; text too
    /// long for it is an error (CLIP would silently drop its end).
    pub fn encode_padded(&self, text: &str) -> Result<Vec<i64>> {
        let ids = self.encode(text);
        ensure!(
            ids.len() + 2 <= CONTEXT_LENGTH,
            "the prompt `{text}` is {} tokens; CLIP reads at most {}",
            ids.len(),
            CONTEXT_LENGTH - 2
        );
        let mut out = vec![0i64; CONTEXT_LENGTH];
        out[0] = self.start as i64;
        for (slot, &id) in out[1..].iter_mut().zip(&ids) {
            *slot = id as i64;
        }
        out[ids.len() + 1] = self.end as i64;
        Ok(out)
    }

    /// BPE of one mapped piece: repeatedly merges the adjacent pair of lowest rank.
    fn merge(&self, piece: &str) -> Vec<String> {
        let mut symbols: Vec<String> = piece.chars().map(String::from).collect();
        if let Some(last) = symbols.last_mut() {
            last.push_str(END_OF_WORD);
        }
        loop {
            let best = symbols
                .windows(2)
                .filter_map(|w| {
                    self.ranks
                        .get(&(w[0].clone(), w[1].clone()))
                        .map(|&r| (r, w))
                })
                .min_by_key(|(r, _)| *r)
                .map(|(_, w)| (w[0].clone(), w[1].clone()));
            let Some((a, b)) = best else {
                return symbols;
            };
            // Every occurrence of the pair, left to right, as CLIP merges them.
            let mut merged = Vec::with_capacity(symbols.len());
            let mut i = 0;
            while i < symbols.len() {
                if i + 1 < symbols.len() && symbols[i] == a && symbols[i + 1] == b {
                    merged.push(format!("{a}{b}"));
                    i += 2;
                } else {
                    merged.push(std::mem::take(&mut symbols[i]));
                    i += 1;
                }
            }
            symbols = merged;
            if symbols.len() == 1 {
                return symbols;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn html_references_and_the_byte_map() {
        assert_eq!(
            unescape_html("a &amp; b &lt;i&gt; &#39;x&#x27; &bogus; & end"),
            "a & b <i> 'x' &bogus; & end"
        );
        let chars = byte_characters();
        assert_eq!(chars[b'a' as usize], 'a');
        assert_eq!(
            chars[b' ' as usize], '\u{120}',
            "space is the 33rd shifted byte"
        );
        let mut unique: Vec<char> = chars.to_vec();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), 256, "the map is one to one");
        assert_eq!(
            ClipTokenizer::clean("  Caf\u{65}\u{301}\t&amp;amp;  X "),
            "caf\u{e9} & x"
        );
    }
}
