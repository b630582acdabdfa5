import pytest

from fastmap_ros.completion.goals import format_goal, goal_names, GoalError, MAX_GOAL_CHARS, parse_goal
from fastmap_ros.model.layers import LAYER_NAMES


@pytest.mark.parametrize('text, expected', [
    ('chair', [1]),
    ('Chair', [1]),
    ('  bed  ', [4]),
    ('bottle\n', [15]),
    ('potted plant', [3]),
    ('Potted_Plant', [3]),
    ('potted-plant', [3]),
    ('POTTEDPLANT', [3]),
    ('dining table', [7]),
    ('Dining_Table', [7]),
    ('tv', [6]),
])
def test_single_names_are_case_space_underscore_hyphen_insensitive(text, expected):
    assert parse_goal(text, LAYER_NAMES) == expected


def test_several_names_keep_order_and_drop_duplicates():
    assert parse_goal('bed, chair,toilet', LAYER_NAMES) == [4, 1, 5]
    assert parse_goal('chair, Chair, bed, CHAIR', LAYER_NAMES) == [1, 4]
    assert parse_goal('cup,', LAYER_NAMES) == [14]


@pytest.mark.parametrize('text', ['', ' ', '\t\n', ' , '])
def test_empty_means_unconditional(text):
    assert parse_goal(text, LAYER_NAMES) == []


def test_unknown_name_lists_valid_names():
    with pytest.raises(GoalError) as err:
        parse_goal('sofa', LAYER_NAMES)
    message = str(err.value)
    assert 'sofa' in message
    for name in LAYER_NAMES[1:]:
        assert name in message
    assert isinstance(err.value, ValueError)


def test_one_unknown_name_rejects_the_whole_string():
    with pytest.raises(GoalError):
        parse_goal('chair, unicorn', LAYER_NAMES)


@pytest.mark.parametrize('text', ['floor', 'Floor', 'chair, floor'])
def test_floor_is_not_a_goal(text):
    with pytest.raises(GoalError, match='not a goal'):
        parse_goal(text, LAYER_NAMES)


def test_long_strings_are_rejected():
    with pytest.raises(GoalError, match='long'):
        parse_goal('chair, ' * 40, LAYER_NAMES)
    assert parse_goal(' ' * (MAX_GOAL_CHARS - 5) + 'chair', LAYER_NAMES) == [1]


@pytest.mark.parametrize('text', ['chair\x00', '\x1b[31mbed', 'cup\x7f', 'tv\u200b'])
def test_non_printable_junk_is_rejected(text):
    with pytest.raises(GoalError):
        parse_goal(text, LAYER_NAMES)


@pytest.mark.parametrize('value', [None, 3, b'chair', ['chair']])
def test_non_strings_are_rejected(value):
    with pytest.raises(GoalError):
        parse_goal(value, LAYER_NAMES)


def test_custom_layer_names():
    names = ('ground', 'Apple Tree', 'rock')
    assert parse_goal('apple_tree, ROCK', names) == [1, 2]
    assert goal_names(names) == ['Apple Tree', 'rock']
    with pytest.raises(GoalError, match='not a goal'):
        parse_goal('ground', names)
    with pytest.raises(GoalError, match='Apple Tree, rock'):
        parse_goal('chair', names)


def test_format_goal_round_trips():
    goals = parse_goal('bed, potted plant', LAYER_NAMES)
    assert format_goal(goals, LAYER_NAMES) == 'bed, potted plant'
    assert parse_goal(format_goal(goals, LAYER_NAMES), LAYER_NAMES) == goals
    assert format_goal([], LAYER_NAMES) == ''
