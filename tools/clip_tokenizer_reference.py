#!/usr/bin/env python3
"""The CLIP BPE vocabulary for avatargen's tokenizer, and the reference token ids its
test compares with (`make clip-vocab` runs the first part).

    python tools/clip_tokenizer_reference.py vocab clip_anytorch-2.6.0-py3-none-any.whl assets/weights
        copies clip/bpe_simple_vocab_16e6.txt.gz and the package's MIT licence (OpenAI's)
        out of the wheel, unpacking nothing else
    python tools/clip_tokenizer_reference.py reference clip_anytorch-2.6.0-py3-none-any.whl OUT.json
        tokenizes the strings below with the package's own SimpleTokenizer (needs the
        PyPI packages ftfy and regex; the module is loaded on its own, so neither torch
        nor torchvision is needed) and writes [{"text", "ids"}] (ids without the start
        and end tokens), the fixture crates/avatargen/tests/data/clip_tokens.json
"""

import importlib.util
import json
import sys
import tempfile
import zipfile
from pathlib import Path

STRINGS = [
    "a long red dress",
    "A photo of a person wearing a Blue denim JACKET.",
    "  spaces\tand\nnewlines   everywhere  ",
    "it's a man's hat, isn't it? they'll see; we'd've",
    "punctuation!!! ... --- ??? (brackets) [square] {curly}",
    "numbers 123 and 4.56 and 7,890",
    "caf\u00e9 na\u00efve r\u00e9sum\u00e9 \u00fcber stra\u00dfe",
    "emoji \U0001F457 dress \U0001F3C3 running",
    "html &amp; entities &lt;b&gt; &quot;quoted&quot; &#39;single&#39;",
    "<|startoftext|>special<|endoftext|> tokens",
    "unbelievably antidisestablishmentarianism supercalifragilistic",
    "\u65e5\u672c\u8a9e\u306e\u30c6\u30ad\u30b9\u30c8 and \u4e2d\u6587",
    "Mixed CASE TeXt With CamelCaseWords",
    "a",
    "",
]

VOCAB = "clip/bpe_simple_vocab_16e6.txt.gz"
LICENSE = "clip_anytorch-2.6.0.dist-info/LICENSE"


def main():
    mode, wheel, out = sys.argv[1], sys.argv[2], Path(sys.argv[3])
    with zipfile.ZipFile(wheel) as z:
        if mode == "vocab":
            out.mkdir(parents=True, exist_ok=True)
            (out / "clip_bpe_simple_vocab_16e6.txt.gz").write_bytes(z.read(VOCAB))
            (out / "LICENSE-clip.txt").write_bytes(
                b"clip_bpe_simple_vocab_16e6.txt.gz comes from the PyPI package clip-anytorch 2.6.0\n\n"
                + z.read(LICENSE)
            )
            return
        with tempfile.TemporaryDirectory() as tmp:
            module = Path(tmp) / "simple_tokenizer.py"
            module.write_bytes(z.read("clip/simple_tokenizer.py"))
            vocab = Path(tmp) / "vocab.txt.gz"
            vocab.write_bytes(z.read(VOCAB))
            spec = importlib.util.spec_from_file_location("simple_tokenizer", module)
            tokenizer_module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(tokenizer_module)
            tokenizer = tokenizer_module.SimpleTokenizer(str(vocab))
            cases = [{"text": s, "ids": tokenizer.encode(s)} for s in STRINGS]
    out.write_text(json.dumps(cases, ensure_ascii=True, indent=1) + "\n")


if __name__ == "__main__":
    main()
