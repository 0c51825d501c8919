"""The two-step visual servoing law of Mariottini, Prattichizzo and Oriolo, the phase
machine around it, and the controller process."""
