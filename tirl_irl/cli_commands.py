"""Subcommands beyond ``tirl demos``; filled in as the trainer, benchmark and RL parts land."""


def add_commands(sub, floats) -> None:
    return None
