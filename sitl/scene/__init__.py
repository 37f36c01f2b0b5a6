"""What the camera sees: the room, the articulated subject and its behaviours, the AI-deck
camera and the renderer that draws them, plus the CNN's target geometry.

One stack serves two users, the flying world (`sitl.world`) and the offline dataset
generator (`perception.dataset`), so that the images a model is trained on come from the
same code as the images it flies on. Nothing here imports the rest of ``sitl`` beyond
`sitl.rotation`, `sitl.truth` and `sitl.schemas` (tested in tests/test_layering.py).

====================  ==================================================================
module                job
====================  ==================================================================
`room`                the room box, its surfaces and their looks
`subject`             the subject's body: specs, poses, the primitives they become
`behaviour`           keyframed behaviours (stand, kneel, ...) over time
`snapshot`            `Scene`: the room and the posed body at one time; Foxglove /scene
`camera`              the HM01B0 pinhole, its mount, the sensor model, the CNN window
`render`              the Scene seen from a camera pose, as a linear grey image
`target`              the head in the drone's ``base`` frame: the CNN's label
====================  ==================================================================
"""
