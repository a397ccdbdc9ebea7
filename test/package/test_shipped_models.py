"""Every shipped model file honours the model contract and has a card that names it.

``models/*.onnx`` are what ``infer`` runs (docs/design.md §4); ``models/README.md`` holds one
card per file, headed by the file's name, whose model id must be the file's own (an id is the
name and the first 12 hex digits of the file's sha256: a file rewritten without its card, or
a card left behind, fails here).
"""

from pathlib import Path

import pytest
from helpers_contract import assert_honours_contract

from edgefbg_ros.runtime.onnx_model import ShapeModel

REPO = Path(__file__).resolve().parents[2]
MODELS = sorted((REPO / 'models').glob('*.onnx'))


def test_the_default_is_among_the_shipped_files():
    from edgefbg_ros.contract import SHIPPED_MODEL
    assert REPO / SHIPPED_MODEL in MODELS


@pytest.mark.parametrize('path', MODELS, ids=lambda p: p.name)
def test_a_shipped_file_honours_the_contract_and_its_card_names_its_id(path):
    assert_honours_contract('model', path)
    card = (REPO / 'models' / 'README.md').read_text()
    heading = f'\n## `{path.name}`\n'
    assert heading in card, f'models/README.md has no card headed {heading.strip()}'
    section = card.split(heading, 1)[1].split('\n## ', 1)[0]
    model_id = ShapeModel(path).model_id
    assert f'**Model id:** `{model_id}`' in section, \
        f'the card of {path.name} does not name its id {model_id}'
