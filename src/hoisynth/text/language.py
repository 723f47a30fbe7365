"""Is a prompt English? The shipped text encoder (MiniLM) and the prompt parsers are English-only.

A German "mit der rechten Hand" embeds close to nothing the model was trained on, and the hand
parser does not read it, so the motion silently ignores the words. This check is deliberately
simple and cheap (no language model): a prompt is *not English* when most of its letters are
outside ASCII, or when it holds more function words of other European languages than English
ones. Function words are short, frequent and nearly disjoint between languages, which is what
makes a count of them a fair guess on one sentence.
"""

from __future__ import annotations

import re

# Frequent English function words and the nouns of this domain.
_ENGLISH = frozenset(
    "the a an and with his her their its it to of on in up from into onto then back "
    "is are he she they person hand hands both left right object table them this that "
    "picks lifts puts takes holds".split()
)
# Frequent function words of German, French, Spanish, Italian, Portuguese and Dutch that are not
# English words (so "die" counts as German only with other German words around it).
_OTHER = (
    frozenset(
        "der die das und mit den dem ein eine einer einem einen nimmt hebt stellt hand "
        "rechten linken beiden auf zur zum sie es ist "
        "le la les et avec une des du sur prend main droite gauche puis "
        "el los las con una del mano derecha izquierda toma levanta pone y "
        "il lo gli della con mano destra sinistra prende e "
        "o os um uma com mão direita esquerda pega "
        "de het een en met hij zij pakt hand rechterhand linkerhand".split()
    )
    - _ENGLISH
)


def looks_english(text: str) -> bool:
    """True unless ``text`` looks clearly non-English (see the module docstring)."""
    letters = [c for c in text if c.isalpha()]
    if not letters:
        return True
    if sum(not c.isascii() for c in letters) > 0.3 * len(letters):
        return False
    words = re.findall(r"[^\W\d_]+", text.lower())
    english = sum(w in _ENGLISH for w in words)
    other = sum(w in _OTHER for w in words)
    return other <= english


def language_warning(text: str) -> str | None:
    """A one-line warning for a prompt that does not look English, else None."""
    if looks_english(text):
        return None
    return (
        "the prompt does not look English; the text encoder and the prompt parser are "
        "English-only, so the motion may not follow it: write the prompt in English"
    )
