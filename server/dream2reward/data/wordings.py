"""Paraphrases of each task's canonical instruction (metaworld_tasks.INSTRUCTIONS).

They let a model train on several wordings per task and be evaluated on wordings held out
from training. TRAIN_WORDINGS entries may be used for training; HELD_OUT_WORDINGS never are
(evaluation only; each task has a terse one, then a longer, conversational one). The canonical
instruction is a training wording too.
"""

from __future__ import annotations

from dream2reward.data.metaworld_tasks import ALL_TASKS, INSTRUCTIONS
from dream2reward.foundations.errors import D2RError

SPLITS: tuple[str, ...] = ("canonical", "train", "held-out")

TRAIN_WORDINGS: dict[str, tuple[str, str]] = {
    "assembly-v3": ("grab the nut and put it on the peg", "lift the nut and fit it over the peg"),
    "basketball-v3": (
        "grab the ball and slam dunk it in the hoop",
        "lift the ball and drop it down through the basket",
    ),
    "bin-picking-v3": (
        "move the puck from one bin to the other",
        "take the puck out of its bin and drop it in the second bin",
    ),
    "box-close-v3": (
        "grab the lid and put it on the box",
        "pick up the box lid and cover the box with it",
    ),
    "button-press-topdown-v3": (
        "push the button down from above",
        "press down on the button from overhead",
    ),
    "button-press-topdown-wall-v3": (
        "push the button down from above, reaching behind the wall",
        "press down from overhead on the button behind the wall",
    ),
    "button-press-v3": ("push the button in", "give the button a press"),
    "button-press-wall-v3": (
        "push in the button behind the wall",
        "reach past the wall and press the button behind it",
    ),
    "coffee-button-v3": (
        "press the coffee machine's button",
        "hit the button on the coffee maker",
    ),
    "coffee-pull-v3": (
        "take the mug out from beneath the coffee machine",
        "slide the mug away from under the coffee maker",
    ),
    "coffee-push-v3": (
        "slide the mug beneath the coffee machine",
        "move the mug under the coffee maker by pushing it",
    ),
    "dial-turn-v3": ("turn the dial all the way around", "spin the dial one full revolution"),
    "disassemble-v3": ("lift the nut off the peg", "take the nut off of the peg"),
    "door-close-v3": ("shut the door", "push the door closed"),
    "door-lock-v3": (
        "turn the lock clockwise to lock the door",
        "lock the door, twisting the lock clockwise",
    ),
    "door-open-v3": ("open the hinged door", "swing the door open on its hinge"),
    "door-unlock-v3": (
        "turn the lock counter-clockwise to unlock the door",
        "twist the door lock anticlockwise so the door unlocks",
    ),
    "drawer-close-v3": ("close the drawer", "slide the drawer shut"),
    "drawer-open-v3": ("open the drawer", "get the drawer open by pulling it"),
    "faucet-close-v3": (
        "turn the faucet clockwise to shut it off",
        "close the faucet by turning it clockwise",
    ),
    "faucet-open-v3": (
        "turn the faucet counter-clockwise to turn it on",
        "open the faucet by turning it counter-clockwise",
    ),
    "hammer-v3": (
        "use the hammer to drive the nail into the wall",
        "grab the hammer and knock the nail into the wall",
    ),
    "hand-insert-v3": ("put the gripper into the hole", "insert the hand in the hole"),
    "handle-press-side-v3": (
        "push the handle down from the side",
        "press the sideways handle down",
    ),
    "handle-press-v3": ("push the handle down", "press down on the handle"),
    "handle-pull-side-v3": ("lift the handle up from the side", "pull the sideways handle upward"),
    "handle-pull-v3": ("lift the handle", "pull up on the handle"),
    "lever-pull-v3": ("lift the lever up", "pull up on the lever"),
    "peg-insert-side-v3": (
        "push the peg into the hole from the side",
        "pick up the peg and slide it sideways into the hole",
    ),
    "peg-unplug-side-v3": (
        "pull the peg out sideways",
        "slide the peg out of its socket to the side",
    ),
    "pick-out-of-hole-v3": ("lift the puck out of the hole", "take the puck out of the hole"),
    "pick-place-v3": (
        "grab the puck and put it at the goal",
        "lift the puck and bring it to the target position",
    ),
    "pick-place-wall-v3": (
        "grab the puck and put it at the goal behind the wall",
        "lift the puck over the wall and bring it to the goal on the other side",
    ),
    "plate-slide-back-side-v3": (
        "push the plate back into the cabinet from the side",
        "move the plate sideways so it slides back into the cabinet",
    ),
    "plate-slide-back-v3": (
        "push the plate back into the cabinet",
        "return the plate to the cabinet by sliding it",
    ),
    "plate-slide-side-v3": (
        "push the plate sideways to the goal",
        "move the plate to the goal by sliding it sideways",
    ),
    "plate-slide-v3": ("push the plate into the goal", "slide the plate until it's in the goal"),
    "push-back-v3": ("slide the puck back to the goal", "push the puck backwards to the target"),
    "push-v3": ("slide the puck to the goal", "move the puck to the goal by pushing it"),
    "push-wall-v3": (
        "slide the puck around the wall to the goal",
        "push the puck past the wall to reach the goal",
    ),
    "reach-v3": ("move the gripper to the goal position", "go to the goal"),
    "reach-wall-v3": (
        "move the gripper to the goal behind the wall",
        "reach past the wall to the goal position",
    ),
    "shelf-place-v3": (
        "grab the puck and put it on the shelf",
        "lift the puck and set it on the shelf",
    ),
    "soccer-v3": ("push the ball into the goal", "score a goal with the ball"),
    "stick-pull-v3": (
        "grab the stick and use it to pull the box",
        "pick up the stick and drag the box toward you with it",
    ),
    "stick-push-v3": (
        "grab the stick and use it to push the box",
        "pick up the stick and shove the box forward with it",
    ),
    "sweep-into-v3": (
        "push the puck across the table into the hole",
        "brush the puck into the hole",
    ),
    "sweep-v3": ("push the puck off the table", "brush the puck off the edge of the table"),
    "window-close-v3": ("close the window", "slide the window shut"),
    "window-open-v3": ("open the window", "slide the window open"),
}

HELD_OUT_WORDINGS: dict[str, tuple[str, str]] = {
    "assembly-v3": (
        "put the nut on the peg",
        "take hold of the nut, carry it over to the peg and slide it down onto it",
    ),
    "basketball-v3": (
        "dunk the ball",
        "lift the ball off the table, bring it over the hoop and push it down through the basket",
    ),
    "bin-picking-v3": (
        "transfer the puck to the other bin",
        "grab the puck sitting in the first bin, lift it out and set it down inside the other bin",
    ),
    "box-close-v3": (
        "close the box",
        "take hold of the lid, lift it and set it down on top of the box so the box is shut",
    ),
    "button-press-topdown-v3": (
        "press the button top-down",
        "come down on the button from directly above it and push it in",
    ),
    "button-press-topdown-wall-v3": (
        "press the button behind the wall top-down",
        "reach over the wall to the button on the other side and push it down from above",
    ),
    "button-press-v3": (
        "hit the button",
        "reach forward to the button and push it in all the way",
    ),
    "button-press-wall-v3": (
        "hit the button behind the wall",
        "go around the wall that blocks the way and push in the button behind it",
    ),
    "coffee-button-v3": (
        "press the coffee button",
        "go over to the coffee machine and press its button in all the way",
    ),
    "coffee-pull-v3": (
        "get the mug out from under the machine",
        "grab the mug sitting under the coffee machine's spout and drag it back out toward you",
    ),
    "coffee-push-v3": (
        "shove the mug under the coffee maker",
        "grab the mug and push it forward until it sits right under the coffee machine's spout",
    ),
    "dial-turn-v3": (
        "spin the dial 360 degrees",
        "put the gripper on the dial and keep turning it until it has gone around once completely",
    ),
    "disassemble-v3": (
        "remove the nut from the peg",
        "grab the nut that's sitting on the peg and pull it up until it's clear of the peg",
    ),
    "door-close-v3": (
        "swing the door shut",
        "the door is open, push it around on its hinge until it's completely closed",
    ),
    "door-lock-v3": (
        "turn the door lock clockwise",
        "put the gripper on the door's lock and twist it clockwise until the door is locked",
    ),
    "door-open-v3": (
        "open the door",
        "grab the door handle and pull so the door swings open around its hinge",
    ),
    "door-unlock-v3": (
        "rotate the lock anticlockwise",
        "push the lock around counter-clockwise until the door is unlocked again",
    ),
    "drawer-close-v3": (
        "shut the drawer",
        "the drawer is sticking out, push it back in until it's fully closed",
    ),
    "drawer-open-v3": (
        "pull out the drawer",
        "grab the drawer handle and slide the drawer out toward you until it's open",
    ),
    "faucet-close-v3": (
        "turn the faucet off clockwise",
        "push the faucet handle around clockwise until the faucet is fully closed",
    ),
    "faucet-open-v3": (
        "turn the tap on anticlockwise",
        "swing the faucet handle around counter-clockwise until the faucet is fully open",
    ),
    "hammer-v3": (
        "drive the nail into the wall",
        "take the hammer by its handle and strike the nail until it's all the way into the wall",
    ),
    "hand-insert-v3": (
        "reach into the hole",
        "lower the robot's hand down until it goes inside the hole in the table",
    ),
    "handle-press-side-v3": (
        "push the side handle down",
        "reach the handle from the side and press it all the way down",
    ),
    "handle-press-v3": (
        "lower the handle",
        "put the gripper on top of the handle and push it down as far as it goes",
    ),
    "handle-pull-side-v3": (
        "raise the side handle",
        "hook the handle from the side and pull it all the way up",
    ),
    "handle-pull-v3": (
        "raise the handle",
        "get under the handle and pull it upward as far as it will go",
    ),
    "lever-pull-v3": (
        "flip the lever up",
        "catch the lever and pull it upward until it's fully raised",
    ),
    "peg-insert-side-v3": (
        "put the peg in the hole sideways",
        "grab the peg, line it up with the hole and push it in horizontally from the side",
    ),
    "peg-unplug-side-v3": (
        "yank the peg out sideways",
        "grab the peg that's plugged into the box and pull it out horizontally, to the side",
    ),
    "pick-out-of-hole-v3": (
        "retrieve the puck from the hole",
        "reach down into the hole, grab the puck at the bottom and lift it up and out",
    ),
    "pick-place-v3": (
        "carry the puck to the goal",
        "grab the puck, lift it off the table and carry it over to the goal position",
    ),
    "pick-place-wall-v3": (
        "carry the puck to the goal behind the wall",
        "pick up the puck, lift it high enough to clear the wall and put it at the goal behind it",
    ),
    "plate-slide-back-side-v3": (
        "return the plate to the cabinet sideways",
        "nudge the plate sideways across the table until it's back inside the cabinet",
    ),
    "plate-slide-back-v3": (
        "put the plate back in the cabinet",
        "push the plate backwards along the table until it's all the way back inside the cabinet",
    ),
    "plate-slide-side-v3": (
        "shove the plate sideways into the goal",
        "push the plate across the table to the side until it ends up in the goal",
    ),
    "plate-slide-v3": (
        "get the plate into the goal",
        "keep the plate flat on the table and push it forward until it's inside the goal",
    ),
    "push-back-v3": (
        "shove the puck back to the goal",
        "push the puck along the table back toward the robot until it reaches the goal",
    ),
    "push-v3": (
        "shove the puck to the target",
        "keep the puck on the table and push it along until it sits on the goal",
    ),
    "push-wall-v3": (
        "get the puck around the wall to the goal",
        "the wall is in the way, so push the puck around it until it gets to the goal",
    ),
    "reach-v3": ("reach the target", "bring the robot's hand to the target point and stop there"),
    "reach-wall-v3": (
        "reach the target behind the wall",
        "go around the wall and bring the hand to the goal point on the other side of it",
    ),
    "shelf-place-v3": (
        "put the puck on the shelf",
        "take the puck off the table, raise it up and set it down on the shelf",
    ),
    "soccer-v3": (
        "get the ball in the net",
        "knock the soccer ball along the table until it rolls into the goal",
    ),
    "stick-pull-v3": (
        "pull the box using the stick",
        "take hold of the stick, hook it onto the box and pull the box back with it",
    ),
    "stick-push-v3": (
        "push the box using the stick",
        "take hold of the stick, put its end against the box and push the box away with it",
    ),
    "sweep-into-v3": (
        "get the puck in the hole",
        "slide the puck along the table with the gripper until it falls into the hole",
    ),
    "sweep-v3": (
        "knock the puck off the table",
        "slide the puck across the table to the edge until it drops off",
    ),
    "window-close-v3": (
        "shut the window",
        "push the sliding window along its track until it's fully closed",
    ),
    "window-open-v3": (
        "get the window open",
        "push the sliding window sideways along its track until it's all the way open",
    ),
}


def wordings(task: str, split: str) -> tuple[str, ...]:
    """The wordings of `task` in `split`: "canonical" (the one of INSTRUCTIONS), "train" (the
    canonical one and the TRAIN_WORDINGS) or "held-out" (the HELD_OUT_WORDINGS, evaluation only)."""
    if split not in SPLITS:
        raise D2RError(f"unknown wording split {split!r}; choose one of {list(SPLITS)}")
    if task not in INSTRUCTIONS:
        raise D2RError(
            f"unknown Meta-World task {task!r}; choose a task from metaworld_tasks.ALL_TASKS: "
            + ", ".join(ALL_TASKS)
        )
    if split == "canonical":
        return (INSTRUCTIONS[task],)
    if split == "train":
        return (INSTRUCTIONS[task], *TRAIN_WORDINGS[task])
    return HELD_OUT_WORDINGS[task]
